"""``/recordings``: upload (multipart, all-or-nothing), get, list, delete."""

from __future__ import annotations

import shutil
import uuid
from typing import TYPE_CHECKING

from fastapi import APIRouter, Request, Response
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from api.deps import CurrentKeyDep, RecordingDep, SessionDep, SessionMakerDep, SettingsDep, StorageDep
from api.errors import ApiError, not_found
from api.pagination import PageDep
from api.schemas import RecordingOut
from api.uploads import StagedUpload, receive_upload, rename_paths
from atcbias.db import access
from atcbias.db.models import new_id
from atcbias.enums import ErrorCode
from atcbias.storage import StorageBackend

if TYPE_CHECKING:
    from estimator.types import Recording

router = APIRouter(tags=["recordings"])

_UPLOAD_DOC = {
    "requestBody": {
        "required": True,
        "content": {"multipart/form-data": {"schema": {
            "type": "object", "required": ["sensors", "files"],
            "properties": {
                "sensors": {"type": "string", "format": "binary", "description": "sensors.json (recording.md)"},
                "files": {"type": "array", "items": {"type": "string", "format": "binary"},
                          "description": "measurement files: CSV, CSV.gz, Parquet, ASTERIX raw or pcap"},
            }}}},
    }
}


def _validate(staged: StagedUpload) -> Recording:
    """Parse the staged files with the contract parser; RecordingError -> 422 naming file, row, column."""
    import recording as recording_io

    try:
        return recording_io.load_recording(staged.sensors.path, [f.path for f in staged.files])
    except recording_io.RecordingError as exc:
        names = staged.display_names()
        raise ApiError(ErrorCode.invalid_recording, rename_paths(str(exc), names),
                       rename_paths(exc.to_details(), names)) from exc


@router.post("/recordings", status_code=201, response_model=RecordingOut, openapi_extra=_UPLOAD_DOC,
             summary="Upload a recording (sensors.json + measurement files)")
async def upload_recording(request: Request, key: CurrentKeyDep, settings: SettingsDep, storage: StorageDep,
                           sessions: SessionMakerDep) -> RecordingOut:
    staging = settings.data_path / "staging" / uuid.uuid4().hex
    staging.mkdir(parents=True)
    try:
        staged = await receive_upload(request, staging=staging, max_bytes=settings.max_upload_bytes,
                                      chunk_bytes=settings.upload_chunk_bytes)
        rec = await run_in_threadpool(_validate, staged)
        return await run_in_threadpool(_store, staged, rec, key.id, storage, sessions)
    finally:
        await run_in_threadpool(shutil.rmtree, staging, True)


def _store(staged: StagedUpload, rec: Recording, api_key_id: str, storage: StorageBackend,
           sessions: sessionmaker[Session]) -> RecordingOut:
    """Move the validated files into storage, then insert the row; on any failure nothing stays behind."""
    rid = new_id()
    prefix = f"recordings/{rid}"
    try:
        sensors_key = f"{prefix}/sensors.json"
        storage.put_file(sensors_key, staged.sensors.path, move=True)
        file_keys = []
        for f in staged.files:
            key = f"{prefix}/files/{f.path.name}"
            storage.put_file(key, f.path, move=True)
            file_keys.append({"name": f.name, "key": key, "bytes": f.bytes})
        with sessions() as session, session.begin():
            row = access.create_recording(session, recording_id=rid, api_key_id=api_key_id, storage_prefix=prefix,
                                          sensors_key=sensors_key, file_keys=file_keys,
                                          sensors=list(rec.setup.sensor_ids), tables=rec.table_counts(),
                                          total_bytes=staged.total_bytes)
            out = RecordingOut.of(row)
    except BaseException:
        storage.delete_prefix(prefix)
        raise
    return out


@router.get("/recordings/{recording_id}", response_model=RecordingOut)
def get_recording(row: RecordingDep) -> RecordingOut:
    return RecordingOut.of(row)


@router.get("/recordings", response_model=list[RecordingOut], summary="List recordings, newest first")
def list_recordings(request: Request, response: Response, key: CurrentKeyDep, session: SessionDep,
                    page: PageDep) -> list[RecordingOut]:
    rows, total = access.list_recordings(session, api_key_id=key.id, limit=page.limit, offset=page.offset)
    page.headers(response, request, total=total)
    return [RecordingOut.of(r) for r in rows]


@router.delete("/recordings/{recording_id}", status_code=204, response_class=Response,
               summary="Delete a recording with its jobs and results")
def delete_recording(recording_id: str, key: CurrentKeyDep, session: SessionDep, storage: StorageDep) -> Response:
    job_ids = access.delete_recording(session, recording_id=recording_id, api_key_id=key.id)
    if job_ids is None:
        raise not_found("recording", recording_id)
    session.commit()
    storage.delete_prefix(f"recordings/{recording_id}")
    for job_id in job_ids:
        storage.delete_prefix(f"jobs/{job_id}")
    return Response(status_code=204)
