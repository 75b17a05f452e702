"""detections.job_id: the detect-batch job that stored a detection, as an indexed column (it was only in
``config.job_id``, a JSON field ``GET /api/detections?job_id=`` and a job's resume had to scan)

Revision ID: 0006
Revises: 0005
Create Date: 2027-03-09 10:00:00
"""
from alembic import op
import sqlalchemy as sa

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("detections", schema=None) as batch_op:
        batch_op.add_column(sa.Column("job_id", sa.Integer(), nullable=True))
        batch_op.create_index("ix_detections_job_id", ["job_id"])
    # the batch detections stored before this revision carry their job in config
    if op.get_bind().dialect.name == "postgresql":
        op.execute("UPDATE detections SET job_id = (config->>'job_id')::integer WHERE config->>'job_id' IS NOT NULL")
    else:
        op.execute("UPDATE detections SET job_id = CAST(json_extract(config, '$.job_id') AS INTEGER) "
                   "WHERE json_extract(config, '$.job_id') IS NOT NULL")


def downgrade() -> None:
    with op.batch_alter_table("detections", schema=None) as batch_op:  # config.job_id still says it
        batch_op.drop_index("ix_detections_job_id")
        batch_op.drop_column("job_id")
