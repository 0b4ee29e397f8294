# Canary with Docker: `docker-compose up -d` starts the server and one CPU worker on SQLite.
#   PostgreSQL instead of SQLite:  CANARY_DATABASE_URL=postgresql+psycopg://canary:canary@postgres:5432/canary \
#                                  docker-compose --profile postgres up -d
#   Ray cluster (head + CPU node):  docker-compose --profile ray up -d   (GPU node: --profile ray-gpu)
# The API token: set CANARY_TOKEN in the environment or an .env file (otherwise one is generated into the
# data volume: `docker-compose exec server cat /data/token`). The dashboard is http://127.0.0.1:8000.
# Checkpoints go to the `artifacts` volume, mounted at /artifacts in every container, so a job requeued from
# one worker resumes on any other.

x-canary: &canary
  build: .
  image: canary:latest
  restart: unless-stopped
  environment: &canary-env
    CANARY_TOKEN: ${CANARY_TOKEN:-}
    CANARY_DATABASE_URL: ${CANARY_DATABASE_URL:-sqlite:////data/canary.db}
    CANARY_ARTIFACT_DIR: /artifacts
    CANARY_WORKER_ARTIFACT_DIR: /artifacts
    CANARY_SERVER: http://server:8000
    # Workers reach the server by its service name: a Host the server must answer (its DNS-rebinding guard).
    CANARY_TRUSTED_HOSTS: '["server"]'
  volumes:
    - data:/data
    - artifacts:/artifacts

services:
  server:
    <<: *canary
    ports:
      - "127.0.0.1:${CANARY_PORT:-8000}:8000"
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8000/api/health"]
      interval: 10s
      timeout: 5s
      retries: 6
      start_period: 20s

  worker:
    <<: *canary
    # The worker reads the token from the shared data volume when CANARY_TOKEN is unset.
    command: ["sh", "-c", "exec canary worker --token \"$${CANARY_TOKEN:-$$(cat /data/token)}\""]
    depends_on:
      server:
        condition: service_healthy
    deploy:
      replicas: 1

  postgres:
    image: postgres:15
    profiles: ["postgres"]
    restart: unless-stopped
    environment:
      POSTGRES_USER: canary
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-canary}
      POSTGRES_DB: canary
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U canary -d canary"]
      interval: 5s
      timeout: 5s
      retries: 10

  ray-head:
    <<: *canary
    profiles: ["ray", "ray-gpu"]
    command: ["ray", "start", "--head", "--port=6379", "--num-gpus=0", "--dashboard-host=0.0.0.0", "--block"]
    shm_size: 2gb
    healthcheck:
      test: ["CMD", "ray", "status", "--address=127.0.0.1:6379"]
      interval: 10s
      timeout: 10s
      retries: 6
      start_period: 20s

  ray-worker:
    <<: *canary
    profiles: ["ray", "ray-gpu"]
    command: ["ray", "start", "--address=ray-head:6379", "--block"]
    shm_size: 2gb
    depends_on:
      ray-head:
        condition: service_healthy

  ray-gpu-worker:
    <<: *canary
    profiles: ["ray-gpu"]
    command: ["ray", "start", "--address=ray-head:6379", "--block"]
    shm_size: 2gb
    depends_on:
      ray-head:
        condition: service_healthy
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: all
              capabilities: [gpu]

  # The Canary worker that submits claimed jobs to the Ray cluster (Ray places them by their resources).
  ray-submitter:
    <<: *canary
    profiles: ["ray", "ray-gpu"]
    command:
      - sh
      - -c
      - exec canary worker --executor ray --ray-address ray-head:6379 --token "$${CANARY_TOKEN:-$$(cat /data/token)}"
    depends_on:
      server:
        condition: service_healthy
      ray-head:
        condition: service_healthy

volumes:
  data:
  artifacts:
  pgdata:
