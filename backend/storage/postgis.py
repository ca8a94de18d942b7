"""Whether PostGIS is there: optional, detected, never required.

The service keeps geometry as GeoJSON (``segments.geometry``, JSON) and matches positions to
the network in Python (backend/network), so it runs on plain PostgreSQL and on SQLite. PostGIS
would only add spatial indexes for ad-hoc GIS queries by analysts; this module tells which
state a database is in, so tools and docs can say so instead of assuming (docs/scale_out.md).
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import Engine, text


@dataclass(frozen=True, slots=True)
class PostgisStatus:
    available: str | None  # the version the server could install (pg_available_extensions), None: not packaged
    installed: str | None  # the version created in this database, None: not created

    def describe(self) -> str:
        if self.installed:
            return f"PostGIS {self.installed} installed (optional; not used by the service)"
        if self.available:
            return f"PostGIS {self.available} available, not installed (optional; not needed)"
        return "PostGIS not available on this server (optional; not needed)"


def detect(engine: Engine) -> PostgisStatus:
    """PostGIS on the database behind ``engine``; SQLite: neither available nor installed."""
    if engine.dialect.name != "postgresql":
        return PostgisStatus(None, None)
    with engine.connect() as connection:
        row = connection.execute(text(
            "SELECT default_version, installed_version FROM pg_available_extensions WHERE name = 'postgis'"
        )).first()
    return PostgisStatus(row[0], row[1]) if row is not None else PostgisStatus(None, None)
