"""What the job functions need from the outside world: settings, database sessions, storage, a name."""

from __future__ import annotations

import os
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path

from sqlalchemy.orm import Session

from atcbias.db.engine import session_scope
from atcbias.procs import worker_name
from atcbias.settings import Settings, get_settings
from atcbias.storage import StorageBackend, open_storage


@dataclass
class Runtime:
    settings: Settings
    storage: StorageBackend
    worker: str = field(default_factory=worker_name)
    """``<host>:<pid>``, stamped on the jobs this process works on (:func:`atcbias.procs.worker_name`)."""

    def session(self) -> AbstractContextManager[Session]:
        """One short transaction (committed at the end of the block, rolled back on error)."""
        return session_scope(self.settings.effective_database_url)

    def parallel_step(self) -> AbstractContextManager[object]:
        """The block of a step that runs beside others (track chunk, association window, conclusion part):
        the linear-algebra libraries limited to ``settings.parallel_step_threads`` threads in it, so that
        workers side by side on one host do not oversubscribe its cores (threadpoolctl: at run time, for the
        libraries numpy and scipy loaded)."""
        if not self.settings.parallel_step_threads:
            return nullcontext()
        from threadpoolctl import threadpool_limits

        return threadpool_limits(limits=self.settings.parallel_step_threads)

    @property
    def cache_dir(self) -> Path:
        """Local copies of stored objects (S3 storage only)."""
        return self.settings.data_path / "cache"


_RUNTIMES: dict[int, Runtime] = {}


def get_runtime() -> Runtime:
    """The runtime of this process (built from the environment's settings on first use)."""
    rt = _RUNTIMES.get(os.getpid())
    if rt is None:
        settings = get_settings()
        settings.ensure_dirs()
        rt = _RUNTIMES[os.getpid()] = Runtime(settings=settings, storage=open_storage(settings))
    return rt
