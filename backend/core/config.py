"""Service configuration, read from ``ADHESION_*`` environment variables and an optional ``.env``."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Literal
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_DATABASE_URL = "sqlite:///adhesion.db"
# The map loads only its own files. Plotly's WebGL traces (regl) compile their draw calls with
# Function(), hence 'unsafe-eval'; plotly injects <style> elements, hence style 'unsafe-inline'.
DEFAULT_CSP = (
    "default-src 'self'; script-src 'self' 'unsafe-eval'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data: blob:; worker-src 'self' blob:; connect-src 'self'; object-src 'none'; "
    "base-uri 'self'; form-action 'self'; frame-ancestors 'none'"
)


class Settings(BaseSettings):
    """Everything the service reads from its environment.

    Names are the field names upper-cased with the ``ADHESION_`` prefix, e.g.
    ``ADHESION_DATABASE_URL``. List values are comma-separated.
    """

    model_config = SettingsConfigDict(
        env_prefix="ADHESION_", env_file=".env", env_file_encoding="utf-8", extra="ignore"
    )

    database_url: str = Field(
        DEFAULT_DATABASE_URL,
        description="sqlite:///PATH or postgresql://USER@HOST[:PORT]/DB",
    )
    zenoh_connect: str = Field("", description="Zenoh endpoints to connect to, comma-separated")
    zenoh_listen: str = Field(
        "tcp/127.0.0.1:7447", description="Zenoh endpoints the embedded router listens on"
    )
    zenoh_config: str = Field(
        "", description="Zenoh config file (json5: TLS, credentials, access control); docs/zenoh_security.md"
    )
    segment_length_m: float = Field(200.0, gt=10.0, le=5000.0)
    low_adhesion_threshold: float = Field(
        0.09, gt=0.0, lt=1.0, description="mu below this is 'low adhesion' (9 %g braking)"
    )
    timezone: str = Field("Europe/London", description="operator's local time zone (days, hours)")
    map_match_max_offset_m: float = Field(
        100.0, gt=0.0, description="a fix farther than this (plus 3 sigma) from every line is off-map"
    )
    raw_retention_days: int = Field(
        35, ge=1, description="how long per-second estimates are kept before only rollups remain"
    )
    calibration: str = Field("", description="calibration files, comma-separated")
    estimator_processes: int = Field(
        0, ge=0, le=64,
        description="child processes an ingest worker runs its vehicles' estimators in; 0: its own thread (docs/load_test.md)",
    )

    # API security and observability (docs/security.md).
    api_auth: Literal["auto", "open", "required"] = Field(
        "auto", description="auto: open when serving on a loopback address only, required otherwise"
    )
    metrics_public: bool = Field(True, description="/metrics and /readyz answer without a token")
    token_in_query: bool = Field(True, description="accept ?access_token= on event-stream GETs (EventSource)")
    cors_origins: str = Field("", description="origins allowed to call the API from a browser, comma-separated")
    max_body_bytes: int = Field(64 * 1024, ge=0, description="largest request body (bytes), except uploads")
    max_upload_bytes: int = Field(50 * 2**20, ge=0, description="largest network file upload (bytes)")
    rate_limit_per_minute: float = Field(600.0, ge=0.0, description="sustained requests per minute per token or IP; 0: off")
    rate_limit_burst: int = Field(120, ge=1, description="requests allowed at once above the sustained rate")
    content_security_policy: str = Field(DEFAULT_CSP, description="Content-Security-Policy of every response")
    hsts_seconds: int = Field(0, ge=0, description="Strict-Transport-Security max-age; 0: not sent (set it behind TLS)")
    log_format: Literal["text", "json"] = Field("text", description="json: one JSON object per log record")
    ready_no_frames_minutes: float = Field(
        5.0, gt=0.0, description="/readyz is degraded when the ingest has had no frame for this long"
    )

    @field_validator("database_url")
    @classmethod
    def _known_scheme(cls, value: str) -> str:
        if not value.startswith(("sqlite:", "postgresql:", "postgresql+psycopg:", "postgres:")):
            raise ValueError("database URL must start with sqlite:/// or postgresql://")
        return value

    @field_validator("timezone")
    @classmethod
    def _known_zone(cls, value: str) -> str:
        try:
            ZoneInfo(value)
        except (ZoneInfoNotFoundError, ValueError) as exc:
            raise ValueError(f"unknown time zone {value!r}") from exc
        return value

    @property
    def zenoh_connect_endpoints(self) -> list[str]:
        return _split(self.zenoh_connect)

    @property
    def zenoh_listen_endpoints(self) -> list[str]:
        return _split(self.zenoh_listen)

    @property
    def calibration_paths(self) -> list[Path]:
        return [Path(p) for p in _split(self.calibration)]

    @property
    def cors_origin_list(self) -> list[str]:
        return _split(self.cors_origins)

    @property
    def zone(self) -> ZoneInfo:
        return ZoneInfo(self.timezone)


def _split(value: str) -> list[str]:
    return [part.strip() for part in value.split(",") if part.strip()]


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings (tests build their own ``Settings`` instead)."""
    return Settings()
