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
demo: $(STAMP)
	$(BIN)/adhesion db upgrade
	$(BIN)/adhesion network import backend/data/demo_network.geojson
	$(BIN)/adhesion serve --demo-fleet 8

# The whole test suite, against SQLite and the local PostgreSQL server.
test: $(STAMP)
	bash .ci/ensure-services.sh
	bash .ci/ensure-chromium.sh
	$(BIN)/python -m pytest

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
