"""Batches: POST many MCAP (or other record) files as multipart, streamed to the blob store; GET progress."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Request, status

from diagnostics.errors import RecordFormatError
from service.deps import EngineDep, require_api_key
from service.errors import NotFound
from service.schemas import ERRORS, BatchFilePublic, BatchPublic, DiagnosisSummary, JobPublic
from service.storage import new_id
from service.uploads import receive_multipart

__all__ = ["router"]

router = APIRouter(tags=["batches"], dependencies=[Depends(require_api_key)], responses=ERRORS)
MAX_FILES = 1000


def _batch(engine, batch_id: str) -> BatchPublic:
    row = engine.repo.batch(batch_id)
    if row is None:
        raise NotFound(f"batch {batch_id!r} does not exist")
    files = [BatchFilePublic(**{k: f[k] for k in BatchFilePublic.model_fields}) for f in row["files"]]
    done = sum(f.status in ("done", "partial") for f in files)
    failed = sum(f.status == "failed" for f in files)
    state = "done" if done + failed == len(files) else ("running" if any(f.status == "running" for f in files)
                                                        else "queued")
    results = [DiagnosisSummary(id=r["id"], machine_id=r["machine_id"], batch_id=batch_id, created=r["created"],
                                condition=r["condition"], confidence=r["confidence"], offset_m=r["offset_m"],
                                angle_rad=r["angle_rad"]) for r in row["results"]]
    return BatchPublic(id=batch_id, machine_id=row["machine_id"], created=row["created"], status=state,
                       files_total=len(files), files_done=done, files_failed=failed,
                       records=sum(f.n_records or 0 for f in files), files=files, results=results)


@router.post("/v1/batches", status_code=status.HTTP_202_ACCEPTED, response_model=BatchPublic,
             openapi_extra={"requestBody": {"content": {"multipart/form-data": {"schema": {
                 "type": "object", "properties": {"files": {"type": "array", "items": {"type": "string",
                                                                                        "format": "binary"}},
                                                   "machine_id": {"type": "string"}}, "required": ["files"]}}}}})
async def create_batch(request: Request, engine: EngineDep) -> BatchPublic:
    """Accept files at once (returns the batch id); each becomes a job; poll GET /v1/batches/{id}."""
    files, fields = await receive_multipart(
        request.headers.get("content-type"), request.stream(), engine.blobs, file_fields=("files",),
        text_fields=("machine_id",), max_files=MAX_FILES, max_file_bytes=engine.settings.max_upload_bytes)
    if not files:
        raise RecordFormatError("the batch has no files: send them in the multipart field 'files'")
    machine_id = fields.get("machine_id") or None
    if machine_id and engine.repo.machine(machine_id) is None:
        raise NotFound(f"machine {machine_id!r} is not registered")
    for f in files:
        engine.repo.add_upload(f.sha256, f.size)
        engine.metrics.ingest_bytes.inc(f.size)
    stored = [(f.filename, f.sha256, f.size) for f in files]
    batch_id = new_id("batch")
    engine.repo.create_batch(batch_id, machine_id, stored, "batch_file")
    return _batch(engine, batch_id)


@router.get("/v1/batches/{batch_id}", response_model=BatchPublic)
def get_batch(batch_id: str, engine: EngineDep) -> BatchPublic:
    return _batch(engine, batch_id)


@router.get("/v1/jobs/{job_id}", response_model=JobPublic)
def get_job(job_id: str, engine: EngineDep) -> JobPublic:
    job = engine.repo.job(job_id)
    if job is None:
        raise NotFound(f"job {job_id!r} does not exist")
    return JobPublic(**{k: job[k] for k in JobPublic.model_fields})
