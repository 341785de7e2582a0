"""docker-compose.yml and the Dockerfile stay in step with the project (no Docker engine here,
so these check what can be checked without one)."""

from pathlib import Path

import yaml

from server.settings import Settings

ROOT = Path(__file__).resolve().parents[1]


def test_compose_environment_names_real_settings():
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    env = compose["services"]["app"]["environment"]
    fields = {f"SOCNAV_{name.upper()}" for name in Settings.model_fields} | {"DATABASE_URL"}
    assert set(env) <= fields, set(env) - fields
    assert env["DATABASE_URL"].startswith("postgresql+psycopg://")
    s = Settings(
        **{k.removeprefix("SOCNAV_").lower(): v for k, v in env.items() if k != "DATABASE_URL"},
        database_url=env["DATABASE_URL"],
    )
    assert s.live_shards == 2


def test_dockerfile_copies_what_exists():
    for line in (ROOT / "Dockerfile").read_text().splitlines():
        if line.startswith("COPY "):
            for src in line.split()[1:-1]:
                assert (ROOT / src).exists(), src
