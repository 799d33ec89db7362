"""loops.ingest: what the reader did to a record, engine.types.IngestFlags as JSON (issue 14).

Until 0004 a loop carried these facts only as the reader's English notes, and
the flags were rebuilt from the sentences whenever a stored loop was read. The
column is filled here once from those notes, with the two sentence openings
app.ingest wrote up to this revision; nothing reads the notes for flags after it.

Revision ID: 0005
Revises: 0004
"""

from __future__ import annotations

import json

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

#: The notes app.ingest wrote when it interpolated irregular time stamps onto
#: the grid (before this revision; the wording is frozen here).
_RESAMPLED_NOTES = ("irregular sampling (steps from", "resampled to the requested grid")


def upgrade() -> None:
    with op.batch_alter_table("loops") as batch:
        batch.add_column(sa.Column("ingest", sa.Text, nullable=False, server_default="{}"))
    loops = sa.table("loops", sa.column("name", sa.String), sa.column("notes", sa.Text),
                     sa.column("ingest", sa.Text))
    conn = op.get_bind()
    for name, notes in conn.execute(sa.select(loops.c.name, loops.c.notes)).all():
        said = json.loads(notes or "[]")
        resampled = any(opening in n for n in said for opening in _RESAMPLED_NOTES)
        conn.execute(loops.update().where(loops.c.name == name).values(
            ingest=json.dumps({"resampled_from_irregular": resampled}, sort_keys=True)))


def downgrade() -> None:
    with op.batch_alter_table("loops") as batch:
        batch.drop_column("ingest")
