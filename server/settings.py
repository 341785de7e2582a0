"""Settings from the environment or `.env` (pydantic-settings); every name is prefixed SOCNAV_
except DATABASE_URL."""

from __future__ import annotations

from functools import cache
from pathlib import Path

from pydantic import AliasChoices, Field
from pydantic_settings import BaseSettings, SettingsConfigDict

ROOT = Path(__file__).resolve().parents[1]
WEB_DIR = ROOT / "web"
"""Static assets (participant page, dashboard), served by the app itself."""


class Settings(BaseSettings):
    """Server configuration. `DATABASE_URL` defaults to a SQLite file under ./data/."""

    model_config = SettingsConfigDict(env_prefix="SOCNAV_", env_file=".env", extra="ignore")

    database_url: str = Field(
        default=f"sqlite:///{ROOT / 'data' / 'socnav.db'}",
        validation_alias=AliasChoices("DATABASE_URL", "SOCNAV_DATABASE_URL"),
    )
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    tick_hz: float = Field(default=60.0, gt=0, le=240)
    frame_fps: float = Field(default=30.0, gt=0, le=60)
    jpeg_quality: int = Field(default=80, ge=10, le=100)
    secret_key: str = Field(default="dev-insecure-change-me", min_length=8)
    frame_workers: int = Field(
        default=2, ge=1, le=32, description="render threads in each shard's render process"
    )
    time_scale: float = Field(
        default=1.0, ge=0.1, le=20.0, description="sim seconds per wall second (pilots only)"
    )
    live_shards: int = Field(default=2, ge=1, le=64, description="worker processes for sessions")
    reconnect_grace_s: float = Field(default=20.0, ge=0, description="pause before interrupting")
    public_url: str | None = Field(default=None, description="base URL printed in links")


@cache
def get_settings() -> Settings:
    """The process's settings (read once)."""
    return Settings()
