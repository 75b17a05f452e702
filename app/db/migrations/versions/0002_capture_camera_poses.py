"""captures.X_WC: camera pose per frame, so the console can project the prior into the image

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-14 17:10:00
"""
from alembic import op
import sqlalchemy as sa

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("captures") as batch:
        batch.add_column(sa.Column("X_WC", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("captures") as batch:
        batch.drop_column("X_WC")
