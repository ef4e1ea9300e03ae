# Production layout: PostgreSQL, Redis (broker and result backend), a one-shot migration job, the API and
# the workers. Start:   docker compose up -d --build
# More workers:         docker compose up -d --scale worker=4
# An API key:           docker compose run --rm migrate atcbias keys create NAME   (the key is the last line)
# API and workers share the storage volume below; workers on other hosts need an S3-compatible store instead:
# set ATCBIAS_STORAGE_URL=s3://bucket/prefix and ATCBIAS_S3_* (they then share only database, broker and store).

x-atcbias-image: &atcbias-image
  image: atc-bias-estimator:local
  build: .

x-atcbias-env: &atcbias-env
  ATCBIAS_DATABASE_URL: postgresql+psycopg://atcbias:${POSTGRES_PASSWORD:-atcbias}@postgres:5432/atcbias
  ATCBIAS_BROKER_URL: redis://redis:6379/0
  ATCBIAS_RESULT_BACKEND: redis://redis:6379/1
  ATCBIAS_DATA_DIR: /data
  ATCBIAS_STORAGE_URL: ${ATCBIAS_STORAGE_URL:-/data/storage}
  ATCBIAS_S3_ENDPOINT_URL: ${ATCBIAS_S3_ENDPOINT_URL:-}
  ATCBIAS_S3_REGION: ${ATCBIAS_S3_REGION:-}
  ATCBIAS_S3_ACCESS_KEY_ID: ${ATCBIAS_S3_ACCESS_KEY_ID:-}
  ATCBIAS_S3_SECRET_ACCESS_KEY: ${ATCBIAS_S3_SECRET_ACCESS_KEY:-}
  ATCBIAS_MAX_UPLOAD_BYTES: ${ATCBIAS_MAX_UPLOAD_BYTES:-2147483648}
  ATCBIAS_CHUNKS: ${ATCBIAS_CHUNKS:-8}
  ATCBIAS_WORKER_CONCURRENCY: ${ATCBIAS_WORKER_CONCURRENCY:-1}
  ATCBIAS_AUTO_MIGRATE: "false"   # the migrate service applies the migrations once
  ATCBIAS_LOG_LEVEL: ${ATCBIAS_LOG_LEVEL:-info}

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: atcbias
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-atcbias}
      POSTGRES_DB: atcbias
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U atcbias -d atcbias"]
      interval: 5s
      timeout: 5s
      retries: 20
    restart: unless-stopped

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 5s
      retries: 20
    restart: unless-stopped

  migrate:
    <<: *atcbias-image
    command: ["atcbias", "db", "upgrade"]
    environment: *atcbias-env
    volumes:
      - storage:/data
    depends_on:
      postgres:
        condition: service_healthy
    restart: "no"

  api:
    <<: *atcbias-image
    command: ["atcbias", "api", "--host", "0.0.0.0", "--port", "8000"]
    environment: *atcbias-env
    ports:
      - "${ATCBIAS_PORT:-8000}:8000"
    volumes:
      - storage:/data
    depends_on:
      migrate:
        condition: service_completed_successfully
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=5)"]
      interval: 10s
      timeout: 10s
      retries: 5
      start_period: 20s
    restart: unless-stopped

  worker:
    <<: *atcbias-image
    command: ["atcbias", "worker"]
    environment: *atcbias-env
    volumes:
      - storage:/data
    depends_on:
      migrate:
        condition: service_completed_successfully
      redis:
        condition: service_healthy
    healthcheck:
      # the worker's node name is atcbias-<pid>@<host>; its main process is PID 1 in the container
      test: ["CMD-SHELL", "celery -A worker.app inspect ping --timeout 10 -d atcbias-1@$$HOSTNAME"]
      interval: 30s
      timeout: 20s
      retries: 3
      start_period: 30s
    stop_grace_period: 2m   # warm shutdown: the running chunk finishes, the rest stays queued
    restart: unless-stopped

volumes:
  pgdata:
  redisdata:
  storage:
