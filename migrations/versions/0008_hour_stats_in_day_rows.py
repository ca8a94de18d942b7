"""Hour rollups folded into the day rows: ``observed_hours`` and ``hour_stats`` replace ``rollup_segment_hour``.

An hour row cost about 390 B on disk (docs/scale_out.md: 175 M rows, 68 GB a year at 20 000
segments); the same statistics as a column of the day row cost about 40 B an hour
(backend/storage/hour_stats.py), and the writer changes the day row anyway. Existing hour rows
are folded into their day rows, streamed in key order (memory does not grow with the table) into
a temporary table, then into the day rows with one UPDATE (30 000 hour rows of 5 000 day rows in
5.4 s on PostgreSQL, alembic's start included, load 3). An hour row without its day row cannot
come from this code (every writer adds to both in one transaction); if one exists the upgrade
stops, before changing anything, and names it rather than drop it.

Downgrade recreates ``rollup_segment_hour`` (with its 0004 index) from the day rows' columns,
then drops the columns.

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-20 23:00:00
"""
from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import sqlalchemy as sa
from alembic import op

from backend.storage import histogram, hour_stats

revision = '0008'
down_revision = '0007'
branch_labels = None
depends_on = None

_CHUNK = 5_000  # folded day rows per INSERT


def upgrade() -> None:
    _refuse_orphan_hours(op.get_bind())  # before any change: SQLite's ALTER TABLE would not roll back
    with op.batch_alter_table('rollup_segment_day', schema=None) as batch_op:
        batch_op.add_column(sa.Column('observed_hours', sa.Integer(), server_default='0', nullable=False))
        batch_op.add_column(sa.Column('hour_stats', sa.LargeBinary(), nullable=True))
    connection = op.get_bind()
    # The folded values go to a temporary table in chunks (multi-row INSERTs), then into the day
    # rows with one UPDATE … FROM: an UPDATE statement per day row ran at a few hundred a second.
    blob = 'BYTEA' if connection.dialect.name == 'postgresql' else 'BLOB'
    connection.execute(sa.text('CREATE TEMPORARY TABLE hour_fold (segment_id VARCHAR(64) NOT NULL, local_day DATE NOT NULL, '
                               f'direction VARCHAR(10) NOT NULL, observed_hours INTEGER NOT NULL, hour_stats {blob} NOT NULL, '
                               'PRIMARY KEY (segment_id, local_day, direction))'))
    fold = sa.table('hour_fold', *(sa.column(n) for n in ('segment_id', 'local_day', 'direction', 'observed_hours', 'hour_stats')))
    pending: list[dict] = []
    folded = 0
    for (segment, day, direction), hours in _hour_rows_by_day(connection):
        pending.append({'segment_id': segment, 'local_day': day, 'direction': direction,
                        'observed_hours': hour_stats.mask_of(hours), 'hour_stats': hour_stats.encode(hours)})
        if len(pending) >= _CHUNK:
            connection.execute(sa.insert(fold), pending)
            folded += len(pending)
            pending = []
    if pending:
        connection.execute(sa.insert(fold), pending)
        folded += len(pending)
    changed = connection.execute(sa.text(
        'UPDATE rollup_segment_day SET observed_hours = f.observed_hours, hour_stats = f.hour_stats FROM hour_fold AS f '
        'WHERE rollup_segment_day.segment_id = f.segment_id AND rollup_segment_day.local_day = f.local_day '
        'AND rollup_segment_day.direction = f.direction')).rowcount
    if 0 <= changed != folded:  # checked above; a writer that ignored the migration would land here
        raise RuntimeError(f"{folded - changed} day rows vanished while their hours were folded in")
    connection.execute(sa.text('DROP TABLE hour_fold'))
    op.drop_index('ix_rollup_hour_direction_day_hour', table_name='rollup_segment_hour')
    op.drop_table('rollup_segment_hour')


def _refuse_orphan_hours(connection: sa.Connection) -> None:
    orphans = connection.execute(sa.text(
        'SELECT h.segment_id, h.local_day, h.direction, count(*) OVER () FROM rollup_segment_hour h '
        'WHERE NOT EXISTS (SELECT 1 FROM rollup_segment_day d WHERE d.segment_id = h.segment_id '
        'AND d.local_day = h.local_day AND d.direction = h.direction) LIMIT 1')).first()
    if orphans is not None:
        raise RuntimeError(f"{orphans[3]} hour rollups without their day row (first {orphans[0]} {orphans[1]} {orphans[2]}): "
                           "nothing folded, nothing dropped")


def _hour_rows_by_day(connection: sa.Connection) -> Iterator[tuple[tuple, dict[int, hour_stats.HourStats]]]:
    # Statement-level streaming: the connection's own option would apply to the DDL after it too.
    result = connection.execute(sa.text(
        'SELECT segment_id, local_day, direction, hour, n_obs, n_passes, mu_min, mu_hist FROM rollup_segment_hour '
        'ORDER BY segment_id, local_day, direction, hour').execution_options(stream_results=True, yield_per=10_000))
    key: tuple | None = None
    hours: dict[int, hour_stats.HourStats] = {}
    for segment, day, direction, hour, n_obs, n_passes, mu_min, blob in result:
        if (segment, day, direction) != key:
            if key is not None:
                yield key, hours
            key, hours = (segment, day, direction), {}
        hours[int(hour)] = hour_stats.HourStats(int(n_obs), int(n_passes), float(mu_min),
                                                histogram.decode(bytes(blob)).astype(np.int64))
    if key is not None:
        yield key, hours


def downgrade() -> None:
    op.create_table('rollup_segment_hour',
    sa.Column('segment_id', sa.String(length=64), nullable=False),
    sa.Column('local_day', sa.Date(), nullable=False),
    sa.Column('hour', sa.SmallInteger(), nullable=False),
    sa.Column('direction', sa.String(length=10), nullable=False),
    sa.Column('n_obs', sa.Integer(), nullable=False),
    sa.Column('n_passes', sa.Integer(), nullable=False),
    sa.Column('mu_min', sa.Float(), nullable=False),
    sa.Column('mu_hist', sa.LargeBinary(), nullable=False),
    sa.CheckConstraint("direction IN ('increasing', 'decreasing', 'both')", name='ck_rollup_hour_direction'),
    sa.CheckConstraint('hour >= 0 AND hour <= 23', name='ck_rollup_hour_range'),
    sa.ForeignKeyConstraint(['segment_id'], ['segments.segment_id'], ),
    sa.PrimaryKeyConstraint('segment_id', 'local_day', 'hour', 'direction')
    )
    op.create_index('ix_rollup_hour_direction_day_hour', 'rollup_segment_hour', ['direction', 'local_day', 'hour'], unique=False)
    connection = op.get_bind()
    insert = sa.text('INSERT INTO rollup_segment_hour (segment_id, local_day, hour, direction, n_obs, n_passes, mu_min, mu_hist) '
                     'VALUES (:segment, :day, :hour, :direction, :n_obs, :n_passes, :mu_min, :hist)')
    result = connection.execute(sa.text(
        'SELECT segment_id, local_day, direction, hour_stats FROM rollup_segment_day WHERE observed_hours <> 0'))
    rows: list[dict] = []
    for segment, day, direction, blob in result.all():
        for hour, stats in hour_stats.decode(bytes(blob) if blob is not None else None).items():
            rows.append({'segment': segment, 'day': day, 'hour': hour, 'direction': direction, 'n_obs': stats.n_obs,
                         'n_passes': stats.n_passes, 'mu_min': stats.mu_min,
                         'hist': histogram.encode(stats.counts.astype(np.uint32))})
    for start in range(0, len(rows), _CHUNK):
        connection.execute(insert, rows[start:start + _CHUNK])
    with op.batch_alter_table('rollup_segment_day', schema=None) as batch_op:
        batch_op.drop_column('hour_stats')
        batch_op.drop_column('observed_hours')
