# Production-like setup: the app on PostgreSQL. `docker compose up` then open
# http://127.0.0.1:8000/admin/ (the demo login is printed in the app's log).
services:
  db:
    image: postgres:15
    environment:
      POSTGRES_USER: socnav
      POSTGRES_PASSWORD: socnav
      POSTGRES_DB: socnav
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U socnav"]
      interval: 2s
      timeout: 3s
      retries: 30
  app:
    build: .
    depends_on:
      db:
        condition: service_healthy
    environment:
      DATABASE_URL: postgresql+psycopg://socnav:socnav@db:5432/socnav
      SOCNAV_SECRET_KEY: change-me-to-a-long-random-string
      SOCNAV_LIVE_SHARDS: "2"
      SOCNAV_PUBLIC_URL: http://127.0.0.1:8000
    ports:
      - "8000:8000"
volumes:
  pgdata:
