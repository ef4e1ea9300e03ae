"""``/recordings``: upload (multipart, all-or-nothing), get, list, delete.

An upload is staged in ``<data_dir>/staging/<random>``, measured (decompressed sizes and rows, 413 beyond
the limits), parsed in a memory-bounded child process once one of ``ATCBIAS_MAX_CONCURRENT_PARSES`` slots is
free (:mod:`api.upload_check`) and only then moved into storage, with the checked tables the parser wrote
(``recordings/<id>/tables/``, :mod:`recording.stored`). Per-key quotas:
``ATCBIAS_MAX_RECORDINGS_PER_KEY`` (429) and ``ATCBIAS_MAX_STORED_BYTES_PER_KEY`` (413). Staging folders left
behind by a crash are removed at start-up and every ``ATCBIAS_STAGING_SWEEP_INTERVAL_S`` once older than
``ATCBIAS_STAGING_MAX_AGE_S``.
"""

from __future__ import annotations

import asyncio
import logging
import shutil
import uuid
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager, suppress

from fastapi import APIRouter, FastAPI, Request, Response
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from api.deps import CurrentKeyDep, RecordingDep, SessionDep, SessionMakerDep, SettingsDep, StorageDep
from api.errors import ApiError, not_found
from api.pagination import PageDep
from api.schemas import RecordingOut
from api.upload_check import Parsed, parse_in_slot, precheck
from api.uploads import StagedUpload, receive_upload, sweep_staging
from atcbias.db import access
from atcbias.db.models import is_id, new_id
from atcbias.enums import ErrorCode
from atcbias.settings import Settings
from atcbias.storage import StorageBackend

log = logging.getLogger("atcbias.api")


@asynccontextmanager
async def staging_sweeper(app: FastAPI) -> AsyncIterator[None]:
    """Remove stale staging folders at start-up (before the first request is served), then every
    ``staging_sweep_interval_s`` in the background."""
    settings: Settings = app.state.settings
    root = settings.data_path / "staging"

    async def sweep() -> None:
        try:
            removed = await run_in_threadpool(sweep_staging, root, settings.staging_max_age_s)
            if removed:
                log.warning("removed %d staging folders left by interrupted uploads", removed)
        except Exception:
            log.exception("sweeping the staging folders failed")

    async def sweep_forever() -> None:
        while True:
            await asyncio.sleep(settings.staging_sweep_interval_s)
            await sweep()

    await sweep()
    task = asyncio.create_task(sweep_forever())
    try:
        yield
    finally:
        task.cancel()
        with suppress(asyncio.CancelledError):
            await task


router = APIRouter(tags=["recordings"], lifespan=staging_sweeper)

_UPLOAD_DOC = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["sensors", "files"],
                    "properties": {
                        "sensors": {"type": "string", "format": "binary", "description": "sensors.json (recording.md)"},
                        "files": {
                            "type": "array",
                            "items": {"type": "string", "format": "binary"},
                            "description": "measurement files: CSV, CSV.gz, Parquet, ASTERIX raw or pcap",
                        },
                    },
                }
            }
        },
    }
}


def check_quota(session: Session, settings: Settings, *, api_key_id: str, adding_bytes: int) -> None:
    """429 when the key keeps ``max_recordings_per_key`` recordings already; 413 when ``adding_bytes`` more
    would take it past ``max_stored_bytes_per_key``."""
    count, stored = access.key_usage(session, api_key_id=api_key_id)
    if count >= settings.max_recordings_per_key:
        raise ApiError(
            ErrorCode.too_many_recordings,
            f"this key keeps {count} recordings (limit "
            f"{settings.max_recordings_per_key}, ATCBIAS_MAX_RECORDINGS_PER_KEY); delete some first",
            {"recordings": count, "max": settings.max_recordings_per_key},
        )
    if stored + adding_bytes > settings.max_stored_bytes_per_key:
        raise ApiError(
            ErrorCode.storage_quota_exceeded,
            f"this key stores {stored} octets of recordings; "
            f"{adding_bytes} more would pass its quota of {settings.max_stored_bytes_per_key} "
            "(ATCBIAS_MAX_STORED_BYTES_PER_KEY); delete some recordings first",
            {"stored_bytes": stored, "upload_bytes": adding_bytes, "max": settings.max_stored_bytes_per_key},
        )


@router.post(
    "/recordings",
    status_code=201,
    response_model=RecordingOut,
    openapi_extra=_UPLOAD_DOC,
    summary="Upload a recording (sensors.json + measurement files)",
)
async def upload_recording(
    request: Request,
    key: CurrentKeyDep,
    settings: SettingsDep,
    storage: StorageDep,
    sessions: SessionMakerDep,
    session: SessionDep,
) -> RecordingOut:
    length = request.headers.get("content-length", "")
    declared = int(length) if length.isdigit() and len(length) < 20 else 0
    check_quota(session, settings, api_key_id=key.id, adding_bytes=min(declared, settings.max_upload_bytes))
    session.commit()  # no transaction stays open during the upload
    staging = settings.data_path / "staging" / uuid.uuid4().hex
    staging.mkdir(parents=True)
    try:
        staged = await receive_upload(
            request, staging=staging, max_bytes=settings.max_upload_bytes, chunk_bytes=settings.upload_chunk_bytes
        )
        await run_in_threadpool(precheck, staged, settings)  # streaming: a few MB whatever the upload
        parsed = await parse_in_slot(request.app.state.parse_slots, staged, settings)
        return await run_in_threadpool(_store, staged, parsed, key.id, storage, sessions, settings)
    finally:
        await run_in_threadpool(shutil.rmtree, staging, True)


def _store(
    staged: StagedUpload,
    rec: Parsed,
    api_key_id: str,
    storage: StorageBackend,
    sessions: sessionmaker[Session],
    settings: Settings,
) -> RecordingOut:
    """Move the validated files into storage, then insert the row; on any failure nothing stays behind."""
    rid = new_id()
    prefix = f"recordings/{rid}"
    with sessions() as session:
        check_quota(session, settings, api_key_id=api_key_id, adding_bytes=staged.total_bytes)
    try:
        sensors_key = f"{prefix}/sensors.json"
        storage.put_file(sensors_key, staged.sensors.path, move=True)
        file_keys = []
        for f in staged.files:
            key = f"{prefix}/files/{f.path.name}"
            storage.put_file(key, f.path, move=True)
            file_keys.append({"name": f.name, "key": key, "bytes": f.bytes})
        _store_tables(storage, prefix, rec)
        with sessions() as session, session.begin():
            row = access.create_recording(
                session,
                recording_id=rid,
                api_key_id=api_key_id,
                storage_prefix=prefix,
                sensors_key=sensors_key,
                file_keys=file_keys,
                sensors=rec.sensors,
                tables=rec.tables,
                total_bytes=staged.total_bytes,
                ingest=rec.ingest,
            )
            out = RecordingOut.of(row)
    except BaseException:
        storage.delete_prefix(prefix)
        raise
    return out


TABLES_FOLDER = "tables"
"""Folder of a stored recording (below its prefix) with its checked tables (``recording.stored``)."""


def _store_tables(storage: StorageBackend, prefix: str, rec: Parsed) -> None:
    """Move the checked tables the parser wrote (parts, then their manifest: a recording has its stored tables
    only once the manifest is there) below ``prefix/tables/``; the workers read these instead of parsing the
    uploaded files again."""
    if rec.stored is None:
        return
    from recording.stored import MANIFEST, read_manifest

    manifest = rec.stored / MANIFEST
    for part in read_manifest(manifest):
        storage.put_file(f"{prefix}/{TABLES_FOLDER}/{part['file']}", rec.stored / part["file"], move=True)
    storage.put_file(f"{prefix}/{TABLES_FOLDER}/{MANIFEST}", manifest, move=True)


@router.get("/recordings/{recording_id}", response_model=RecordingOut)
def get_recording(row: RecordingDep) -> RecordingOut:
    return RecordingOut.of(row)


@router.get("/recordings", response_model=list[RecordingOut], summary="List recordings, newest first")
def list_recordings(
    request: Request, response: Response, key: CurrentKeyDep, session: SessionDep, page: PageDep
) -> list[RecordingOut]:
    rows, total = access.list_recordings(session, api_key_id=key.id, limit=page.limit, offset=page.offset)
    page.headers(response, request, total=total)
    return [RecordingOut.of(r) for r in rows]


@router.delete(
    "/recordings/{recording_id}",
    status_code=204,
    response_class=Response,
    summary="Delete a recording with its jobs and results",
)
def delete_recording(recording_id: str, key: CurrentKeyDep, session: SessionDep, storage: StorageDep) -> Response:
    job_ids = None
    if is_id(recording_id):  # another form names no recording (and PostgreSQL refuses some, e.g. a NUL)
        job_ids = access.delete_recording(session, recording_id=recording_id, api_key_id=key.id)
    if job_ids is None:
        raise not_found("recording", recording_id)
    session.commit()
    storage.delete_prefix(f"recordings/{recording_id}")
    for job_id in job_ids:
        storage.delete_prefix(f"jobs/{job_id}")
    return Response(status_code=204)
