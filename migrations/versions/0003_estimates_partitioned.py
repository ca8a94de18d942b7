"""PostgreSQL: raw estimates partitioned by UTC day (backend/storage/partitions.py).

SQLite keeps one plain table (nothing to do). On PostgreSQL the table is rebuilt as
``PARTITION BY RANGE (time)`` with a default partition and one partition per day that already
holds rows (and the next 7 days); rows are copied, the id sequence is kept. The primary key
becomes (id, time): PostgreSQL requires the partition key in every unique constraint.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-12 23:50:00
"""
from __future__ import annotations

import datetime as dt

from alembic import op
from sqlalchemy import text

revision = '0003'
down_revision = '0002'
branch_labels = None
depends_on = None

INDEXES = {
    "ix_estimates_time": "(time)",
    "ix_estimates_segment_time": "(segment_id, time)",
    "ix_estimates_line_chainage": "(line_id, chainage_m)",
    "ix_estimates_vehicle_time": "(vehicle_pk, time)",
}
FOREIGN_KEYS = {
    "estimates_vehicle_pk_fkey": "FOREIGN KEY (vehicle_pk) REFERENCES vehicles (id)",
    "estimates_segment_id_fkey": "FOREIGN KEY (segment_id) REFERENCES segments (segment_id)",
    "estimates_pass_id_fkey": "FOREIGN KEY (pass_id) REFERENCES passes (id)",
}


def _rebuild(partitioned: bool) -> None:
    """Rename the current table aside, create the new shape, copy the rows, drop the old one."""
    op.execute("ALTER SEQUENCE estimates_id_seq OWNED BY NONE")
    op.execute("ALTER TABLE estimates RENAME TO estimates_old")
    op.execute("ALTER TABLE estimates_old RENAME CONSTRAINT estimates_pkey TO estimates_old_pkey")
    for name in INDEXES:
        op.execute(f"ALTER INDEX {name} RENAME TO {name}_old")
    for name in FOREIGN_KEYS:
        op.execute(f"ALTER TABLE estimates_old RENAME CONSTRAINT {name} TO {name}_old")

    shape = " PARTITION BY RANGE (time)" if partitioned else ""
    op.execute(f"CREATE TABLE estimates (LIKE estimates_old INCLUDING DEFAULTS){shape}")
    key = "(id, time)" if partitioned else "(id)"
    op.execute(f"ALTER TABLE estimates ADD CONSTRAINT estimates_pkey PRIMARY KEY {key}")
    for name, definition in FOREIGN_KEYS.items():
        op.execute(f"ALTER TABLE estimates ADD CONSTRAINT {name} {definition}")
    for name, columns in INDEXES.items():
        op.execute(f"CREATE INDEX {name} ON estimates {columns}")

    if partitioned:
        from backend.storage.partitions import DEFAULT_PARTITION, ensure_day_partitions

        connection = op.get_bind()
        op.execute(f"CREATE TABLE {DEFAULT_PARTITION} PARTITION OF estimates DEFAULT")
        days = connection.execute(text("SELECT DISTINCT (time AT TIME ZONE 'UTC')::date FROM estimates_old")).scalars().all()
        today = dt.datetime.now(dt.UTC).date()
        for day in sorted({*days, *(today + dt.timedelta(days=k) for k in range(8))}):
            ensure_day_partitions(connection, day, day)

    op.execute("INSERT INTO estimates SELECT * FROM estimates_old")
    op.execute("DROP TABLE estimates_old")
    op.execute("ALTER SEQUENCE estimates_id_seq OWNED BY estimates.id")


def upgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        _rebuild(partitioned=True)


def downgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        _rebuild(partitioned=False)  # the partitions go with the old table
