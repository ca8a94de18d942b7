"""``boot_id`` up to 128 characters wherever it is stored, as the wire format allows (backend/codec.py).

``vehicle_boots``, ``frame_ledger`` and ``frame_ledger_ranges`` had ``VARCHAR(64)``: PostgreSQL
refused a valid frame whose ``boot_id`` was 65…128 characters long, and the batch holding it
failed. On PostgreSQL widening a ``varchar`` changes only the catalogue (no table rewrite); on
SQLite, which does not enforce the length, the tables are copied (batch mode) so that the
declared type matches the models. ``estimates`` (partitioned on PostgreSQL) has no ``boot_id``.
Downgrade narrows back and refuses while any stored ``boot_id`` is longer than 64 characters
(cutting it could merge two boots' frames).

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-20 16:30:00
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0005'
down_revision = '0004'
branch_labels = None
depends_on = None

TABLES = ('vehicle_boots', 'frame_ledger', 'frame_ledger_ranges')
OLD_LENGTH, NEW_LENGTH = 64, 128


def _retype(old: int, new: int) -> None:
    for table in TABLES:
        with op.batch_alter_table(table) as batch:
            batch.alter_column('boot_id', existing_type=sa.String(length=old), type_=sa.String(length=new), existing_nullable=False)


def upgrade() -> None:
    _retype(OLD_LENGTH, NEW_LENGTH)


def downgrade() -> None:
    connection = op.get_bind()
    for table in TABLES:
        longer = connection.execute(sa.text(f"SELECT count(*) FROM {table} WHERE length(boot_id) > {OLD_LENGTH}")).scalar()
        if longer:
            raise RuntimeError(f"cannot downgrade below 0005: {longer} rows of {table} have a boot_id longer than {OLD_LENGTH} characters")
    _retype(NEW_LENGTH, OLD_LENGTH)
