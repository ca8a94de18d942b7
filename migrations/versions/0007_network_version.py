"""A network version: a token that changes whenever ``segments`` changes.

The national maps read every segment's geometry on every request only to find their cached
per-segment parts (docs/scale_out.md, national scale). ``network_version`` holds one row whose
``token`` triggers redraw at random on every INSERT, UPDATE or DELETE of ``segments`` (and
TRUNCATE on PostgreSQL), in the writing transaction: a reader that sees the same token sees the
same segments, whoever wrote them (``network import``, the benchmark's ``COPY``, a manual fix).
PostgreSQL: one statement-level trigger (one update per import statement); SQLite has row
triggers only (one update per segment written, on a network import).

Downgrade drops the triggers and the table; ``segments`` is not touched either way.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-20 17:30:00
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0007'
down_revision = '0006'
branch_labels = None
depends_on = None

TABLE = 'network_version'
PG_FUNCTION = 'network_version_bump'
PG_TRIGGER = 'segments_network_version'
SQLITE_EVENTS = ('insert', 'update', 'delete')
PG_RANDOM = '(floor(random() * 9.0e18))::bigint'


def upgrade() -> None:
    op.create_table(
        TABLE,
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('token', sa.BigInteger(), nullable=False),
        sa.PrimaryKeyConstraint('id'),
    )
    if op.get_bind().dialect.name == 'postgresql':
        op.execute(f'INSERT INTO {TABLE} (id, token) VALUES (1, {PG_RANDOM})')
        op.execute(f"""
            CREATE FUNCTION {PG_FUNCTION}() RETURNS trigger LANGUAGE plpgsql AS $$
            BEGIN
                UPDATE {TABLE} SET token = {PG_RANDOM} WHERE id = 1;
                RETURN NULL;
            END $$""")
        op.execute(f'CREATE TRIGGER {PG_TRIGGER} AFTER INSERT OR UPDATE OR DELETE OR TRUNCATE ON segments '
                   f'FOR EACH STATEMENT EXECUTE FUNCTION {PG_FUNCTION}()')
    else:
        op.execute(f'INSERT INTO {TABLE} (id, token) VALUES (1, random())')
        for event in SQLITE_EVENTS:
            op.execute(f'CREATE TRIGGER segments_network_version_{event} AFTER {event.upper()} ON segments '
                       f'BEGIN UPDATE {TABLE} SET token = random() WHERE id = 1; END')


def downgrade() -> None:
    if op.get_bind().dialect.name == 'postgresql':
        op.execute(f'DROP TRIGGER IF EXISTS {PG_TRIGGER} ON segments')
        op.execute(f'DROP FUNCTION IF EXISTS {PG_FUNCTION}()')
    else:
        for event in SQLITE_EVENTS:
            op.execute(f'DROP TRIGGER IF EXISTS segments_network_version_{event}')
    op.drop_table(TABLE)
