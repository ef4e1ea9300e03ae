"""The service database: models, engines/sessions, data-access functions and migrations."""

from atcbias.db.engine import get_engine, normalize_url, session_factory, session_scope
from atcbias.db.models import STATE_CHUNK, ApiKey, Base, Job, JobArtifact, JobReport, RecordingRow

__all__ = [
    "get_engine",
    "normalize_url",
    "session_factory",
    "session_scope",
    "Base",
    "ApiKey",
    "RecordingRow",
    "Job",
    "JobArtifact",
    "JobReport",
    "STATE_CHUNK",
]
