"""Typed FastAPI dependencies: settings, database session, storage, Celery client, the caller's API key and the
recording or job of the path that belongs to it (404 otherwise)."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from typing import Annotated

from celery import Celery
from fastapi import Depends, Request
from sqlalchemy.orm import Session, sessionmaker

from api.errors import ApiError, not_found
from atcbias.db import access
from atcbias.db.models import ApiKey, Job, RecordingRow, is_id
from atcbias.enums import ErrorCode
from atcbias.settings import Settings
from atcbias.storage import StorageBackend

log = logging.getLogger("atcbias.api")


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_sessionmaker(request: Request) -> sessionmaker[Session]:
    return request.app.state.sessions


def get_session(request: Request) -> Iterator[Session]:
    """A session for one request; handlers commit what they change, anything else is rolled back. A
    connection lost meanwhile (database restarted) is dropped quietly here: the request itself has already
    been answered (503 when it needed the database)."""
    session = request.app.state.sessions()
    try:
        yield session
    finally:
        try:
            session.close()
        except Exception as exc:  # the rollback of close() on a dead connection
            log.warning(
                "closing a database session failed (%s: %s); its connection is dropped", type(exc).__name__, exc
            )
            try:
                session.invalidate()
            except Exception:
                pass


def get_storage(request: Request) -> StorageBackend:
    return request.app.state.storage


def get_celery(request: Request) -> Celery:
    return request.app.state.celery


SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
SessionMakerDep = Annotated[sessionmaker[Session], Depends(get_sessionmaker)]
StorageDep = Annotated[StorageBackend, Depends(get_storage)]
CeleryDep = Annotated[Celery, Depends(get_celery)]

_BEARER = {"WWW-Authenticate": "Bearer"}


def current_key(request: Request, session: SessionDep) -> ApiKey:
    """The API key of ``Authorization: Bearer <key>`` (401 missing/unknown, 403 revoked). The lookup's
    transaction is ended at once (SQLite: it must not hold the write lock during a long upload)."""
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if not header:
        raise ApiError(
            ErrorCode.missing_api_key,
            "send the API key as 'Authorization: Bearer <key>' (create one with 'atcbias keys create NAME')",
            headers=_BEARER,
        )
    if scheme.lower() != "bearer" or not token.strip():
        raise ApiError(ErrorCode.invalid_api_key, "the Authorization header must be 'Bearer <key>'", headers=_BEARER)
    key = access.authenticate_api_key(session, token=token)
    session.commit()
    if key is None:
        raise ApiError(ErrorCode.invalid_api_key, "unknown API key", headers=_BEARER)
    if key.revoked_at is not None:
        raise ApiError(ErrorCode.revoked_api_key, f"API key {key.name!r} was revoked at {key.revoked_at.isoformat()}")
    return key


CurrentKeyDep = Annotated[ApiKey, Depends(current_key)]


def owned_recording(recording_id: str, key: CurrentKeyDep, session: SessionDep) -> RecordingRow:
    """The recording ``{recording_id}`` of the path if it belongs to the caller's key; 404 otherwise (also for
    an id of another form than the service's, without a query)."""
    row = access.get_recording(session, recording_id=recording_id, api_key_id=key.id) if is_id(recording_id) else None
    if row is None:
        raise not_found("recording", recording_id)
    return row


def owned_job(job_id: str, key: CurrentKeyDep, session: SessionDep) -> Job:
    """The job ``{job_id}`` of the path if it belongs to the caller's key; 404 otherwise (also for an id of
    another form than the service's, without a query)."""
    job = access.get_job(session, job_id=job_id, api_key_id=key.id) if is_id(job_id) else None
    if job is None:
        raise not_found("job", job_id)
    return job


RecordingDep = Annotated[RecordingRow, Depends(owned_recording)]
JobDep = Annotated[Job, Depends(owned_job)]
