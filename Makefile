# The two commands a new machine needs (see README): `make demo` and `make test`.
# Both create the local virtual environment .venv from requirements.lock on first use.
PY ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test venv clean

venv: $(STAMP)

$(STAMP): pyproject.toml requirements.lock
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r requirements.lock
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	touch $(STAMP)

# The demo: API + web map + Zenoh ingest on SQLite (./adhesion.db), the demo network, 8 simulated vehicles.
# Once the live demo is up, 90 days of history for the seasonal map are written in the background
# (niced; docs/backfill.md; raw per-second rows only for the last week, to keep the file small).
# Days already there are skipped, so a second `make demo` adds only what is missing.
demo: $(STAMP)
	$(BIN)/adhesion db upgrade
	$(BIN)/adhesion network import backend/data/demo_network.geojson
	(sleep 90; ADHESION_RAW_RETENTION_DAYS=7 nice -n 10 $(BIN)/adhesion fleet --vehicles 8 --backfill 90 > demo-backfill.log 2>&1) &
	$(BIN)/adhesion serve --demo-fleet 8

# The whole test suite, against SQLite and the local PostgreSQL server.
test: $(STAMP)
	bash .ci/ensure-services.sh
	bash .ci/ensure-chromium.sh
	$(BIN)/python -m pytest

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
