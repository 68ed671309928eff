# evsched with PostgreSQL. Not run on the development machine (no Docker daemon).
#   docker compose -f docker/compose.yaml up --build
# One service replica runs the receding-horizon loop: with PostgreSQL a session-level advisory lock
# (pg_try_advisory_lock) elects it; further replicas serve HTTP from the same database.
services:
  db:
    image: postgres:16-alpine
    environment:
      POSTGRES_USER: evsched
      POSTGRES_PASSWORD: evsched
      POSTGRES_DB: evsched
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U evsched -d evsched"]
      interval: 5s
      timeout: 3s
      retries: 20

  evsched:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["evsched", "serve", "--host", "0.0.0.0"]
    environment:
      EVSCHED_DATABASE_URL: postgresql+psycopg://evsched:evsched@db:5432/evsched
      EVSCHED_CLOCK: accelerated
      EVSCHED_ACCEL_FACTOR: "60"
      EVSCHED_TIME_BUDGET_S: "10"
    ports:
      - "8000:8000"
    depends_on:
      db:
        condition: service_healthy
    restart: unless-stopped

volumes:
  pgdata:
