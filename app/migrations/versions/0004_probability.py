"""The triage list's P(stiction): analyses.probability (issue 17).

Revision ID: 0004
Revises: 0003
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("analyses", sa.Column("probability", sa.Float, nullable=True))


def downgrade() -> None:
    op.drop_column("analyses", "probability")
