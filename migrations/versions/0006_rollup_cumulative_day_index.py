"""Index the running sums by (direction, local_day): a seasonal map reads its two ends by day.

``maps_store.seasonal`` needs, per segment, the running-sum row of the range's last day and the
one of the day before its first (``rollup_cumulative.range_sums``). Probing the primary key
(segment_id, direction, local_day) for both ends of every segment was 40 000 index descents for
a national map, ≈ 0.6–0.9 s of index page reads (docs/scale_out.md, national scale); with this
index the rows of exactly those two days are two range scans, and only segments not observed on
those days are probed. About 7 B per row (B-tree deduplication of the repeated keys).

On PostgreSQL the index is built ``CONCURRENTLY`` (ingest keeps writing running sums meanwhile).
Downgrade drops it; no row is changed either way.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-20 17:00:00
"""
from __future__ import annotations

from alembic import op

revision = '0006'
down_revision = '0005'
branch_labels = None
depends_on = None

INDEX, TABLE, COLUMNS = 'ix_rollup_cumulative_direction_day', 'rollup_segment_cumulative', ['direction', 'local_day']


def upgrade() -> None:
    if op.get_bind().dialect.name == 'postgresql':
        with op.get_context().autocommit_block():
            op.create_index(INDEX, TABLE, COLUMNS, unique=False, postgresql_concurrently=True, if_not_exists=True)
    else:
        op.create_index(INDEX, TABLE, COLUMNS, unique=False)


def downgrade() -> None:
    op.drop_index(INDEX, table_name=TABLE)
