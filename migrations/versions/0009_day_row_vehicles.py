"""The day rows keep the set of vehicles they count: ``rollup_segment_day.vehicle_pks``.

``n_vehicles`` (distinct vehicles on a segment that local day) was recounted from the passes table
on every batch that touched the row: every pass of the segment that day and the day before, read
back into Python. That cost grows with the day's traffic (a busy segment's row is rewritten by
most batches), so the worker's storage CPU per frame rose through the day. With the set in the
row, a batch adds its own passes' vehicles to it: work per batch, whatever the day holds
(backend/storage/rollup_writes.py, docs/storage.md).

The column is nullable and nothing is filled here: NULL means "not known", and the writer recounts
such a row from the passes (as before) the next time a batch touches it, then keeps the set. Rows
written by ``adhesion backfill`` start NULL in the same way.

Downgrade drops the column; ``n_vehicles`` stays as it is.

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-21 22:40:00
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0009'
down_revision = '0008'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('rollup_segment_day', schema=None) as batch_op:
        batch_op.add_column(sa.Column('vehicle_pks', sa.LargeBinary(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('rollup_segment_day', schema=None) as batch_op:
        batch_op.drop_column('vehicle_pks')
