"""detections without a door (no map: POST /api/captures/{id}/detect): detections.door_id and
door_version become nullable; detections.applied_door_id names the door a detection was applied to
(for a door-less detection the apply request names it; for the others it is the detection's door)

Revision ID: 0005
Revises: 0004
Create Date: 2027-03-02 10:00:00
"""
from alembic import op
import sqlalchemy as sa

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

FK_APPLIED_DOOR = "fk_detections_applied_door_id_doors"


def upgrade() -> None:
    with op.batch_alter_table("detections", schema=None) as batch_op:
        batch_op.alter_column("door_id", existing_type=sa.Integer(), nullable=True)
        batch_op.alter_column("door_version", existing_type=sa.Integer(), nullable=True)
        batch_op.add_column(sa.Column("applied_door_id", sa.Integer(), nullable=True))
        batch_op.create_foreign_key(FK_APPLIED_DOOR, "doors", ["applied_door_id"], ["id"], ondelete="SET NULL")
    # detections applied before this revision were applied to their own door
    op.execute("UPDATE detections SET applied_door_id = door_id WHERE applied_at IS NOT NULL")


def downgrade() -> None:
    # the old schema cannot hold a detection without a door: those rows go (their estimates with them)
    op.execute("DELETE FROM detections WHERE door_id IS NULL")
    with op.batch_alter_table("detections", schema=None) as batch_op:
        batch_op.drop_constraint(FK_APPLIED_DOOR, type_="foreignkey")
        batch_op.drop_column("applied_door_id")
        batch_op.alter_column("door_version", existing_type=sa.Integer(), nullable=False)
        batch_op.alter_column("door_id", existing_type=sa.Integer(), nullable=False)
