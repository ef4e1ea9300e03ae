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
- Declaring a queue is idempotent across processes: the stock transport serialises its check-then-insert
  with a lock of its own process only, so an API and a worker declaring the same new queue at once could
  make the worker die at start-up on ``UNIQUE constraint failed: kombu_queue.name``. Here the loser of that
  race reads the winner's row. ``atcbias serve`` also declares the queue before it starts the worker.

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
from sqlalchemy.exc import IntegrityError, OperationalError

POLLING_INTERVAL_S = 0.1
OPEN_ATTEMPTS = 10
DECLARE_ATTEMPTS = 5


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

    def _lookup_queue(self, queue: str) -> Any:
        return self.session.query(self.queue_cls).filter(self.queue_cls.name == queue).first()

    def _get_or_create(self, queue: str) -> Any:
        """The queue's row, created if missing; another process creating it at the same moment is fine."""
        for attempt in range(DECLARE_ATTEMPTS):
            obj = self._lookup_queue(queue)
            if obj is not None:
                return obj
            obj = self.queue_cls(queue)
            self.session.add(obj)
            try:
                self.session.commit()
                return obj
            except IntegrityError:  # created by another process since the lookup: read its row
                self.session.rollback()
            except OperationalError:  # locked: try again
                self.session.rollback()
                time.sleep(0.05 * (attempt + 1))
        obj = self._lookup_queue(queue)
        if obj is None:
            raise OperationalError(f"declare queue {queue}", {}, RuntimeError("the queue row could not be created"))
        return obj

    def _get(self, queue: str, timeout: float | None = None) -> Any:
        obj = self._get_or_create(queue)
        if self.session.bind.name == "sqlite":
            self.session.execute(text("BEGIN IMMEDIATE TRANSACTION"))
        try:
            msg = (
                self.session.query(self.message_cls)
                .with_for_update()
                .filter(self.message_cls.queue_id == obj.id)
                .filter(self.message_cls.visible != False)  # noqa: E712 - SQL expression
                .order_by(self.message_cls.sent_at)
                .order_by(self.message_cls.id)
                .limit(1)
                .first()
            )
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


def ensure_broker_tables(broker_url: str, queues: tuple[str, ...] = ()) -> None:
    """Create the broker's tables (``broker_url`` = ``sqla+<sqlalchemy url>``) and the rows of ``queues``
    before processes share it."""
    from kombu import Connection

    with Connection(broker_url.removeprefix("sqla+"), transport=Transport) as conn:
        channel = conn.default_channel
        channel._open()
        for queue in queues:
            channel._get_or_create(queue)
