"""Running sums of the day rollups (seasonal maps in two rows per segment); day-rollup index.

``rollup_segment_cumulative`` is filled from the existing ``rollup_segment_day`` rows, days low
counted against the configured ``ADHESION_LOW_ADHESION_THRESHOLD`` (as the service will write
them; a service running with another threshold rebuilds a segment's rows on its next write, and
the seasonal map counts the day rows meanwhile). The day rollups' ``local_day`` index becomes
``(direction, local_day)`` and the hour rollups' ``(direction, local_day, hour)``: every map query
filters on those (docs/scale_out.md, EXPLAIN).
Downgrade drops the derived table and restores the index; no day or hour row is changed either
way.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-20 13:30:00
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0004'
down_revision = '0003'
branch_labels = None
depends_on = None

CHUNK = 20_000  # day rows per read while filling


def _fill() -> None:
    from backend.core.config import Settings
    from backend.storage.rollup_cumulative import running_rows

    threshold = Settings().low_adhesion_threshold
    connection = op.get_bind()
    target = sa.table("rollup_segment_cumulative", *(sa.column(n) for n in (
        "segment_id", "direction", "local_day", "days_observed", "days_low", "low_threshold", "mu_hist")))
    segments = connection.execute(sa.text("SELECT DISTINCT segment_id FROM rollup_segment_day ORDER BY segment_id")).scalars().all()
    for start in range(0, len(segments), 200):
        chunk = segments[start:start + 200]
        rows = connection.execute(
            sa.text("SELECT segment_id, direction, local_day, mu_p10, mu_hist FROM rollup_segment_day "
                    "WHERE segment_id IN :ids ORDER BY segment_id, direction, local_day").bindparams(sa.bindparam("ids", expanding=True)),
            {"ids": chunk},
        ).all()
        values = running_rows([tuple(r) for r in rows], threshold)
        for k in range(0, len(values), CHUNK):
            connection.execute(sa.insert(target), values[k:k + CHUNK])


def upgrade() -> None:
    op.create_table('rollup_segment_cumulative',
    sa.Column('segment_id', sa.String(length=64), nullable=False),
    sa.Column('direction', sa.String(length=10), nullable=False),
    sa.Column('local_day', sa.Date(), nullable=False),
    sa.Column('days_observed', sa.Integer(), nullable=False),
    sa.Column('days_low', sa.Integer(), nullable=False),
    sa.Column('low_threshold', sa.Float(), nullable=False),
    sa.Column('mu_hist', sa.LargeBinary(), nullable=False),
    sa.CheckConstraint("direction IN ('increasing', 'decreasing', 'both')", name='ck_rollup_cumulative_direction'),
    sa.ForeignKeyConstraint(['segment_id'], ['segments.segment_id'], ),
    sa.PrimaryKeyConstraint('segment_id', 'direction', 'local_day')
    )
    _fill()
    op.drop_index('ix_rollup_day_day', table_name='rollup_segment_day')
    op.create_index('ix_rollup_day_direction_day', 'rollup_segment_day', ['direction', 'local_day'], unique=False)
    op.drop_index('ix_rollup_hour_day', table_name='rollup_segment_hour')
    op.create_index('ix_rollup_hour_direction_day_hour', 'rollup_segment_hour', ['direction', 'local_day', 'hour'], unique=False)


def downgrade() -> None:
    op.drop_index('ix_rollup_hour_direction_day_hour', table_name='rollup_segment_hour')
    op.create_index('ix_rollup_hour_day', 'rollup_segment_hour', ['local_day'], unique=False)
    op.drop_index('ix_rollup_day_direction_day', table_name='rollup_segment_day')
    op.create_index('ix_rollup_day_day', 'rollup_segment_day', ['local_day'], unique=False)
    op.drop_table('rollup_segment_cumulative')
