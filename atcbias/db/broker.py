"""Celery broker on a SQL database for the embedded service (no broker server): kombu's SQLAlchemy transport
with two changes that matter for a job queue.

- It polls every :data:`POLLING_INTERVAL_S` instead of every second (the stock transport's default; with one
  message in flight per worker process a job of a few dozen short tasks would otherwise wait a second
  before each of them).
- A SQLite broker file runs in WAL mode with a busy timeout, and the first open of the database (which
  creates the tables) is retried: two processes starting at once (API and worker) race to create the file
  and its tables, and the loser's transient error must not be taken for a lost connection (kombu would
  then close the channel it is about to publish on). :func:`ensure_broker_tables` creates them up front.
- A delivered message is deleted instead of being kept with ``visible = false`` forever (the stock transport
  never reads such rows again either), so the broker file does not grow without end.

Selected by ``ATCBIAS_BROKER_URL=sqla+<sqlalchemy url>`` (see :meth:`atcbias.settings.Settings.celery_config`).
Message loss when a worker dies holding a message is covered by the job sweep (``worker/sweeper.py``).
"""

from __future__ import annotations

import time
from json import loads
from queue import Empty
from typing import Any

from kombu.transport import sqlalchemy as kombu_sqla
from kombu.utils.encoding import bytes_to_str
from sqlalchemy import Engine, event, text
from sqlalchemy.exc import OperationalError

POLLING_INTERVAL_S = 0.1
OPEN_ATTEMPTS = 10


class Channel(kombu_sqla.Channel):
    def _engine_from_config(self) -> Engine:
        engine = super()._engine_from_config()
        if engine.dialect.name == "sqlite":
            @event.listens_for(engine, "connect")
            def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
                cur = dbapi_connection.cursor()
                cur.execute("PRAGMA busy_timeout=60000")
                cur.execute("PRAGMA journal_mode=WAL")
                cur.close()
        return engine

    def _open(self) -> Any:
        for attempt in range(OPEN_ATTEMPTS):
            try:
                return super()._open()
            except OperationalError:  # the engine is cached only once its tables exist: try again
                if attempt == OPEN_ATTEMPTS - 1:
                    raise
                time.sleep(0.1 * (attempt + 1))

    def _get(self, queue: str, timeout: float | None = None) -> Any:
        obj = self._get_or_create(queue)
        if self.session.bind.name == "sqlite":
            self.session.execute(text("BEGIN IMMEDIATE TRANSACTION"))
        try:
            msg = (self.session.query(self.message_cls).with_for_update()
                   .filter(self.message_cls.queue_id == obj.id)
                   .filter(self.message_cls.visible != False)  # noqa: E712 - SQL expression
                   .order_by(self.message_cls.sent_at).order_by(self.message_cls.id)
                   .limit(1).first())
            if msg is None:
                raise Empty()
            payload = msg.payload
            self.session.delete(msg)
            return loads(bytes_to_str(payload))
        finally:
            self.session.commit()


class Transport(kombu_sqla.Transport):
    Channel = Channel
    polling_interval = POLLING_INTERVAL_S


def ensure_broker_tables(broker_url: str) -> None:
    """Create the broker's tables (``broker_url`` = ``sqla+<sqlalchemy url>``) before processes share it."""
    from kombu import Connection

    with Connection(broker_url.removeprefix("sqla+"), transport=Transport) as conn:
        conn.default_channel._open()
