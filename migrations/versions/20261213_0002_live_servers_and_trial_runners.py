"""Live servers and trial runners: which server runs a trial, and whether it is alive.

Several machines can serve one study against one PostgreSQL; a starting server interrupts
only the running trials whose server is gone (see server/db/models.py LiveServer).

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13 12:12:15.398949
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "live_server",
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("url", sa.String(length=255), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("heartbeat_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_live_server")),
    )
    with op.batch_alter_table("live_server", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_live_server_url"), ["url"], unique=False)

    with op.batch_alter_table("trial", schema=None) as batch_op:
        batch_op.add_column(sa.Column("runner", sa.String(length=32), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("trial", schema=None) as batch_op:
        batch_op.drop_column("runner")

    with op.batch_alter_table("live_server", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_live_server_url"))

    op.drop_table("live_server")
