"""Controller tunings the user supplies per loop (issue 18): Kc, Ti, action.

Revision ID: 0003
Revises: 0002
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "tunings",
        sa.Column("loop", sa.String(200), primary_key=True),
        sa.Column("kc", sa.Float, nullable=False),
        sa.Column("ti", sa.Float, nullable=True),
        sa.Column("action", sa.String(16), nullable=False),
        sa.Column("updated_at", sa.Float, nullable=False),
    )


def downgrade() -> None:
    op.drop_table("tunings")
