# LoopScope for a plant that outgrows one machine: the app, PostgreSQL, a Dask
# scheduler and two Dask workers (scale with `docker compose up --scale worker=N`).
#
#   export LOOPSCOPE_ADMIN_TOKEN=$(python3 -c "import secrets; print(secrets.token_urlsafe(32))")
#   export POSTGRES_PASSWORD=$(python3 -c "import secrets; print(secrets.token_urlsafe(24))")
#   docker compose -p loopscope up -d --build     (or docker-compose, Debian's 1.29)
#   open http://<host>:8000/?token=$LOOPSCOPE_ADMIN_TOKEN
#
# The workers run the same image, so engine and Dask versions always match the app.
# The workers mount the app's /data volume: they then read each loop's samples and parse the
# uploads themselves (the app checks that they see its data directory; workers that don't
# get the samples shipped with each task instead).
#
# Where no image registry is reachable (CI here) the images come from Debian's
# packages instead: docker/build-images.sh, then
#   LOOPSCOPE_IMAGE=loopscope:ci LOOPSCOPE_DB_IMAGE=loopscope-postgres:ci docker-compose up -d --no-build
# No top-level `name:`: Debian's docker-compose 1.29 refuses it; `-p loopscope` (or
# COMPOSE_PROJECT_NAME=loopscope) keeps the volumes' names stable.

x-image: &image
  build: .
  image: ${LOOPSCOPE_IMAGE:-loopscope:latest}
  restart: unless-stopped

services:
  app:
    <<: *image
    ports:
      - "${LOOPSCOPE_HTTP_PORT:-8000}:8000"
    environment:
      LOOPSCOPE_DB: postgresql+psycopg://loopscope:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@db:5432/loopscope
      LOOPSCOPE_SCHEDULER: tcp://scheduler:8786
      LOOPSCOPE_ADMIN_TOKEN: ${LOOPSCOPE_ADMIN_TOKEN:?set LOOPSCOPE_ADMIN_TOKEN (at least 16 characters)}
      LOOPSCOPE_DATA_DIR: /data/data
      LOOPSCOPE_MAX_UPLOAD_BYTES: ${LOOPSCOPE_MAX_UPLOAD_BYTES:-209715200}
    volumes:
      - loopscope-data:/data
    depends_on:
      db:
        condition: service_healthy
      scheduler:
        condition: service_started

  db:
    image: ${LOOPSCOPE_DB_IMAGE:-postgres:16-alpine}  # or docker/postgres (Debian's PostgreSQL)
    restart: unless-stopped
    environment:
      POSTGRES_USER: loopscope
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
      POSTGRES_DB: loopscope
    volumes:
      - loopscope-db:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U loopscope -d loopscope"]
      interval: 5s
      timeout: 5s
      retries: 20

  scheduler:
    <<: *image
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 8786), 3)"]
      interval: 10s
      timeout: 5s
      retries: 10

  worker:
    <<: *image
    command: ["dask", "worker", "tcp://scheduler:8786", "--nworkers", "1", "--nthreads", "2",
              "--memory-limit", "4GiB", "--no-dashboard"]
    volumes:
      - loopscope-data:/data
    deploy:
      replicas: 2
    healthcheck:  # the image's HEALTHCHECK is the app's; a worker is healthy while it reaches the scheduler
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('scheduler', 8786), 3)"]
      interval: 30s
      timeout: 5s
      retries: 3
    depends_on:
      - scheduler

volumes:
  loopscope-data:
  loopscope-db:
