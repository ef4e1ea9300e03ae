"""The service's shared vocabularies: the job states (with the state machine) and the error codes.

One definition each, used by the database models, the API's schemas and routes, the workers and the CLI
(``api`` and ``worker`` both import ``atcbias``; they never import each other).
"""

from __future__ import annotations

import enum


class JobStatus(enum.StrEnum):
    """State of a job (``jobs.status``, ``GET /jobs/{id}`` ``status``)."""

    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"

    @property
    def terminal(self) -> bool:
        """True for the end states (succeeded, failed, cancelled)."""
        return self in (JobStatus.succeeded, JobStatus.failed, JobStatus.cancelled)


TRANSITIONS: dict[JobStatus, frozenset[JobStatus]] = {
    JobStatus.queued: frozenset({JobStatus.running, JobStatus.failed, JobStatus.cancelled}),
    JobStatus.running: frozenset({JobStatus.succeeded, JobStatus.failed, JobStatus.cancelled}),
    JobStatus.succeeded: frozenset(),
    JobStatus.failed: frozenset(),
    JobStatus.cancelled: frozenset(),
}
"""The job state machine: queued -> running -> succeeded | failed | cancelled (and queued -> failed|cancelled)."""

ACTIVE = (JobStatus.queued, JobStatus.running)
"""States of a job that is not finished (it counts towards ``ATCBIAS_MAX_ACTIVE_JOBS_PER_KEY``)."""


class ErrorCode(enum.StrEnum):
    """Machine codes of errors: the ``error.code`` of an API error response and of a failed job.

    The HTTP status of the codes the API answers with is in ``api.errors.HTTP_STATUS``; the codes below
    "job errors" are only ever the ``error.code`` of a failed job.
    """

    # API errors (and job errors where both apply)
    bad_request = "bad_request"
    invalid_upload = "invalid_upload"
    invalid_recording = "invalid_recording"
    missing_api_key = "missing_api_key"
    invalid_api_key = "invalid_api_key"
    revoked_api_key = "revoked_api_key"
    not_found = "not_found"
    method_not_allowed = "method_not_allowed"
    job_not_finished = "job_not_finished"
    upload_too_large = "upload_too_large"
    unsupported_media_type = "unsupported_media_type"
    invalid_request = "invalid_request"
    invalid_options = "invalid_options"
    not_encodable = "not_encodable"
    """The requested download format cannot carry the data: a corrected table as ASTERIX with a sensor without
    sac/sic in sensors.json or a value beyond the format's range (422; CSV and Parquet always work)."""
    too_many_active_jobs = "too_many_active_jobs"
    too_many_recordings = "too_many_recordings"
    """The key keeps ``ATCBIAS_MAX_RECORDINGS_PER_KEY`` recordings already (429)."""
    storage_quota_exceeded = "storage_quota_exceeded"
    """The upload would take the key past ``ATCBIAS_MAX_STORED_BYTES_PER_KEY`` (413)."""
    service_unavailable = "service_unavailable"
    broker_unavailable = "broker_unavailable"
    database_unavailable = "database_unavailable"
    """The service database does not answer (503: try again later)."""
    storage_unavailable = "storage_unavailable"
    """The storage is full or does not answer (503: try again later)."""
    internal_error = "internal_error"
    # job errors
    worker_lost = "worker_lost"
    """The worker process running the job died ``ATCBIAS_MAX_WORKER_LOSSES`` times (killed, out of memory)."""
    storage_error = "storage_error"
    """The recording's files could not be read from storage (missing object, unreachable store)."""
    estimation_failed = "estimation_failed"
    """The estimator rejected the data (a value or arithmetic error in the computation)."""
    worker_error = "worker_error"
    """A transient failure (database, broker, storage connection) persisted beyond the task's retries."""
