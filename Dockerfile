# The service image: one image for the API, the ingest workers, the simulated fleet and the
# one-shot migration job (docker-compose.yml). Versions come from requirements.lock, as on a dev machine.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 NUMBA_CACHE_DIR=/tmp/numba-cache
WORKDIR /app

COPY requirements.lock ./
RUN pip install --no-cache-dir -r requirements.lock

COPY pyproject.toml README.md ./
COPY backend ./backend
COPY estimator ./estimator
COPY migrations ./migrations
COPY frontend ./frontend
RUN pip install --no-cache-dir --no-deps --no-build-isolation -e . \
    && useradd --system --uid 10001 adhesion
USER adhesion

EXPOSE 8000
ENTRYPOINT ["adhesion"]
CMD ["serve", "--host", "0.0.0.0"]
