# The scale-out topology (docs/scale_out.md): a Zenoh router (zenohd), PostgreSQL with PostGIS,
# the API + web map, N sharded ingest workers, and the simulated fleet.
#
#   docker compose up -d --scale ingest=3
#
# First write the router's secrets (per-vehicle passwords, TLS certificates, client configs;
# git-ignored) into deploy/zenoh/, see deploy/zenoh/README.md:
#
#   adhesion zenoh-config --fleet demo --vehicles sim0001-sim0050 --workers ingest \
#       --listen tls/0.0.0.0:7447 --connect tls/zenohd:7447 \
#       --self-signed-tls localhost,zenohd,127.0.0.1 --out deploy/zenoh
#
# and an API token for the map and the timetabling tools once the stack is up:
#
#   docker compose exec api adhesion token create --name map --scope read
#
# Docker cannot run on the development machine; the same topology runs there without Docker,
# on loopback, with `python deploy/run_local.py` (an `adhesion router` stands in for zenohd).
# tests/deploy/test_compose.py checks every command and variable here against the CLI and settings.

x-adhesion-env: &adhesion-env
  ADHESION_DATABASE_URL: postgresql://adhesion@postgres:5432/adhesion
  ADHESION_TIMEZONE: Europe/London
  ADHESION_RAW_RETENTION_DAYS: "35"

services:
  # TLS only, a password per vehicle, default-deny access control: a vehicle may publish only
  # under its own key (docs/zenoh_security.md). zenohd reads the config's relative paths from
  # its working directory, hence working_dir.
  zenohd:
    image: eclipse/zenoh:1.10.2
    working_dir: /etc/zenoh/secured
    command: ["-c", "/etc/zenoh/secured/router.json5"]
    volumes:
      - ./deploy/zenoh:/etc/zenoh/secured:ro
    ports:
      - "7447:7447"
    healthcheck:
      test: ["CMD-SHELL", "nc -z 127.0.0.1 7447"]
      interval: 10s
      timeout: 3s
      retries: 5
    restart: unless-stopped

  postgres:
    image: postgis/postgis:15-3.4
    environment:
      POSTGRES_USER: adhesion
      POSTGRES_DB: adhesion
      POSTGRES_HOST_AUTH_METHOD: trust  # only reachable on the compose network; set a password for real use
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "adhesion", "-d", "adhesion"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  # One-shot: schema migrations and the network, before anything writes.
  migrate:
    build: .
    environment: *adhesion-env
    entrypoint: ["sh", "-c", "adhesion db upgrade && adhesion network import backend/data/demo_network.geojson"]
    depends_on:
      postgres:
        condition: service_healthy
    restart: "no"

  api:
    build: .
    command: ["serve", "--host", "0.0.0.0", "--port", "8000", "--no-ingest"]
    environment:
      <<: *adhesion-env
      ADHESION_API_AUTH: required
    ports:
      - "8000:8000"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2)"]
      interval: 10s
      timeout: 3s
      retries: 5
    depends_on:
      migrate:
        condition: service_completed_successfully
    restart: unless-stopped

  # Scale with --scale ingest=N: the workers share the vehicles by rendezvous hashing over the
  # live members of the shard group; a worker that joins or leaves moves only its share.
  ingest:
    build: .
    command: ["ingest", "--shard-group", "main", "--status-port", "9100"]
    environment:
      <<: *adhesion-env
      ADHESION_ZENOH_CONFIG: /etc/zenoh/clients/ingest-ingest.json5
      # each worker's estimators in this many child processes: one per core given to the container
      ADHESION_ESTIMATOR_PROCESSES: "2"
    volumes:
      - ./deploy/zenoh/clients:/etc/zenoh/clients:ro
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:9100/healthz', timeout=2)"]
      interval: 30s
      timeout: 3s
      retries: 3
    depends_on:
      zenohd:
        condition: service_healthy
      migrate:
        condition: service_completed_successfully
    restart: unless-stopped

  fleet:
    build: .
    command: ["fleet", "--vehicles", "50", "--config", "/etc/zenoh/clients"]  # one session per vehicle
    environment: *adhesion-env
    volumes:
      - ./deploy/zenoh/clients:/etc/zenoh/clients:ro
    depends_on:
      zenohd:
        condition: service_healthy
      ingest:
        condition: service_started
    restart: unless-stopped

volumes:
  pgdata:
