"""The service database: models, engines/sessions, data-access functions and migrations."""

from atcbias.db.engine import get_engine, normalize_url, session_factory, session_scope
from atcbias.db.models import (STATE_CHUNK, TRANSITIONS, ApiKey, Base, CellResult, Job, JobArtifact, JobReport,
                               JobStatus, RecordingRow, SensorResult, TargetResult)

__all__ = ["get_engine", "normalize_url", "session_factory", "session_scope", "Base", "ApiKey", "RecordingRow",
           "Job", "JobArtifact", "JobReport", "JobStatus", "SensorResult", "TargetResult", "CellResult",
           "STATE_CHUNK", "TRANSITIONS"]
