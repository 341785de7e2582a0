# socnav-assist server image (used by docker-compose.yml).
FROM python:3.11-slim
WORKDIR /app
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
COPY requirements.lock pyproject.toml README.md ./
COPY sim sim
COPY assist assist
COPY server server
COPY bridge bridge
COPY web web
COPY migrations migrations
COPY alembic.ini socnav ./
RUN ./socnav --help > /dev/null
EXPOSE 8000
CMD ["./socnav", "serve", "--host", "0.0.0.0", "--port", "8000"]
