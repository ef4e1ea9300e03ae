"""The report JSON is a job's one stored result: drop the per-term copies and the per-table row counts.

``sensor_results``, ``target_results`` and ``cell_results`` held every term of ``job_reports.report`` a second
time and nothing read them (the API serves the report and its rows from the JSON); ``recordings.radar_rows``,
``adsb_rows`` and ``wam_rows`` repeated ``recordings.tables``. The downgrade brings the tables back empty and
the counts filled in from ``recordings.tables``.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-20
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

COUNTS = {"radar_rows": "radar", "adsb_rows": "adsb", "wam_rows": "wam"}


def upgrade() -> None:
    for table in ("sensor_results", "target_results", "cell_results"):
        with op.batch_alter_table(table, schema=None) as batch_op:
            batch_op.drop_index(batch_op.f(f"ix_{table}_job_id"))
        op.drop_table(table)
    with op.batch_alter_table("recordings", schema=None) as batch_op:
        for column in COUNTS:
            batch_op.drop_column(column)


def _term_columns() -> list[sa.Column]:
    return [
        sa.Column("term", sa.String(length=64), nullable=False),
        sa.Column("estimate", sa.Float(), nullable=True),
        sa.Column("sigma", sa.Float(), nullable=True),
        sa.Column("ci_low", sa.Float(), nullable=True),
        sa.Column("ci_high", sa.Float(), nullable=True),
        sa.Column("crlb_sigma", sa.Float(), nullable=True),
        sa.Column("observable", sa.Boolean(), nullable=False),
    ]


def _job_fk(table: str) -> sa.ForeignKeyConstraint:
    return sa.ForeignKeyConstraint(["job_id"], ["jobs.id"], name=op.f(f"fk_{table}_job_id_jobs"), ondelete="CASCADE")


def downgrade() -> None:
    with op.batch_alter_table("recordings", schema=None) as batch_op:
        for column in COUNTS:
            batch_op.add_column(sa.Column(column, sa.BigInteger(), nullable=False, server_default="0"))
    recordings = sa.table(
        "recordings",
        sa.column("id", sa.String),
        sa.column("tables", sa.JSON),
        *(sa.column(c, sa.BigInteger) for c in COUNTS),
    )
    conn = op.get_bind()
    for rid, tables in conn.execute(sa.select(recordings.c.id, recordings.c.tables)).all():
        counts = {c: int((tables or {}).get(t, 0)) for c, t in COUNTS.items()}
        conn.execute(recordings.update().where(recordings.c.id == rid).values(**counts))
    with op.batch_alter_table("recordings", schema=None) as batch_op:
        for column in COUNTS:
            batch_op.alter_column(column, server_default=None)

    op.create_table(
        "cell_results",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("job_id", sa.String(length=32), nullable=False),
        sa.Column("sensor", sa.String(length=100), nullable=False),
        sa.Column("cell_x", sa.Integer(), nullable=False),
        sa.Column("cell_y", sa.Integer(), nullable=False),
        sa.Column("center_lat_deg", sa.Float(), nullable=False),
        sa.Column("center_lon_deg", sa.Float(), nullable=False),
        sa.Column("plots", sa.BigInteger(), nullable=False),
        *_term_columns(),
        _job_fk("cell_results"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_cell_results")),
        sa.UniqueConstraint(
            "job_id",
            "sensor",
            "cell_x",
            "cell_y",
            "term",
            name=op.f("uq_cell_results_job_id_sensor_cell_x_cell_y_term"),
        ),
    )
    op.create_table(
        "sensor_results",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("job_id", sa.String(length=32), nullable=False),
        sa.Column("sensor", sa.String(length=100), nullable=False),
        sa.Column("channel", sa.String(length=16), nullable=False),
        sa.Column("plots", sa.BigInteger(), nullable=False),
        sa.Column("targets", sa.Integer(), nullable=False),
        sa.Column("noise_range_m", sa.Float(), nullable=True),
        sa.Column("noise_azimuth_deg", sa.Float(), nullable=True),
        *_term_columns(),
        _job_fk("sensor_results"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_sensor_results")),
        sa.UniqueConstraint(
            "job_id", "sensor", "channel", "term", name=op.f("uq_sensor_results_job_id_sensor_channel_term")
        ),
    )
    op.create_table(
        "target_results",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("job_id", sa.String(length=32), nullable=False),
        sa.Column("target", sa.String(length=100), nullable=False),
        sa.Column("address", sa.String(length=6), nullable=True),
        sa.Column("mode3a", sa.String(length=4), nullable=True),
        sa.Column("plots", sa.BigInteger(), nullable=True),
        *_term_columns(),
        _job_fk("target_results"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_target_results")),
        sa.UniqueConstraint("job_id", "target", "term", name=op.f("uq_target_results_job_id_target_term")),
    )
    for table in ("sensor_results", "target_results", "cell_results"):
        with op.batch_alter_table(table, schema=None) as batch_op:
            batch_op.create_index(batch_op.f(f"ix_{table}_job_id"), ["job_id"], unique=False)
