"""Machines: register (JSON or TOML), list, get, update, delete; their library; their diagnoses."""

from __future__ import annotations

import tempfile
from typing import Annotated

from fastapi import APIRouter, Depends, Query, Request, Response, status
from fastapi.responses import JSONResponse
from pydantic import ValidationError

from diagnostics.errors import RecordFormatError
from service.deps import EngineDep, require_api_key
from service.engine import Engine, diagnose_in_worker
from service.errors import NotFound
from service.schemas import (
    ERRORS,
    DiagnosisAccepted,
    DiagnosisPublic,
    DiagnosisSummary,
    LibraryPublic,
    MachineCreate,
    MachinePublic,
    Page,
)
from service.storage import new_id
from simulator.config import RigConfig, format_validation_error
from simulator.errors import ModelError
from simulator.examples import load_rig

__all__ = ["router"]

router = APIRouter(prefix="/v1/machines", tags=["machines"], dependencies=[Depends(require_api_key)], responses=ERRORS)


def _public(engine: Engine, row: dict) -> MachinePublic:
    lib = engine.repo.library(row["rig_hash"])
    library = None
    if lib:
        job = engine.repo.job(lib["job_id"]) if lib["job_id"] else None
        library = LibraryPublic(rig_hash=row["rig_hash"], status=lib["status"], job_id=lib["job_id"],
                                progress=job["progress"] if job else None, error=lib["error"])
    rig = RigConfig.from_toml_text(row["rig_toml"])
    return MachinePublic(id=row["id"], name=row["name"], rig_name=rig.name, rig_hash=row["rig_hash"],
                         rig_toml=row["rig_toml"], created=row["created"], updated=row["updated"], library=library)


def _rig(body: MachineCreate) -> RigConfig:
    given = [x is not None for x in (body.rig, body.rig_toml, body.rig_config)]
    if sum(given) != 1:
        raise ModelError("give exactly one of rig (a bundled name), rig_toml or rig_config")
    if body.rig is not None:
        if body.rig != "paper":
            raise ModelError(f"rig={body.rig!r} is not a bundled rig (bundled: paper)")
        return load_rig("paper")
    if body.rig_toml is not None:
        return RigConfig.from_toml_text(body.rig_toml, source="rig_toml")
    return RigConfig.from_mapping(body.rig_config or {}, source="rig_config")


async def _body(request: Request) -> MachineCreate:
    if request.headers.get("content-type", "").split(";")[0].strip() in ("application/toml", "text/toml"):
        text = (await request.body()).decode("utf-8", errors="replace")
        return MachineCreate(id=request.query_params.get("id", ""), name=request.query_params.get("name", ""),
                             rig_toml=text)
    try:
        return MachineCreate.model_validate_json(await request.body())
    except ValidationError as exc:
        raise ModelError(f"invalid machine: {format_validation_error(exc)}") from None


@router.get("", response_model=Page[MachinePublic])
def list_machines(engine: EngineDep) -> Page[MachinePublic]:
    rows = [_public(engine, r) for r in engine.repo.machines()]
    return Page(data=rows, count=len(rows))


@router.post("", status_code=status.HTTP_201_CREATED, response_model=MachinePublic,
             openapi_extra={"requestBody": {"content": {
                 "application/json": {"schema": MachineCreate.model_json_schema()},
                 "application/toml": {"schema": {"type": "string"}}}}})
async def create_machine(request: Request, engine: EngineDep) -> MachinePublic:
    body = await _body(request)
    if engine.repo.machine(body.id) is not None:
        raise ModelError(f"machine {body.id!r} exists already: PUT /v1/machines/{body.id} updates it")
    row = engine.register_machine(body.id, body.name or body.id, _rig(body))
    return _public(engine, row)


@router.get("/{machine_id}", response_model=MachinePublic)
def get_machine(machine_id: str, engine: EngineDep) -> MachinePublic:
    row = engine.repo.machine(machine_id)
    if row is None:
        raise NotFound(f"machine {machine_id!r} is not registered")
    return _public(engine, row)


@router.put("/{machine_id}", response_model=MachinePublic)
async def update_machine(machine_id: str, request: Request, engine: EngineDep) -> MachinePublic:
    body = await _body(request)
    if body.id != machine_id:
        raise ModelError(f"id={body.id!r} in the body does not match the path {machine_id!r}")
    if engine.repo.machine(machine_id) is None:
        raise NotFound(f"machine {machine_id!r} is not registered")
    return _public(engine, engine.register_machine(machine_id, body.name or machine_id, _rig(body)))


@router.delete("/{machine_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_machine(machine_id: str, engine: EngineDep) -> Response:
    if not engine.repo.delete_machine(machine_id):
        raise NotFound(f"machine {machine_id!r} is not registered")
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get("/{machine_id}/library", response_model=LibraryPublic)
def get_library(machine_id: str, engine: EngineDep) -> LibraryPublic:
    public = get_machine(machine_id, engine)
    if public.library is None:
        raise NotFound(f"machine {machine_id!r} has no library yet")
    return public.library


@router.post("/{machine_id}/diagnoses", response_model=DiagnosisPublic,
             responses={202: {"model": DiagnosisAccepted}},
             openapi_extra={"requestBody": {"content": {t: {"schema": {"type": "string", "format": "binary"}}
                                                        for t in ("application/json", "text/csv",
                                                                  "application/octet-stream")}}})
async def diagnose_record(machine_id: str, request: Request, engine: EngineDep) -> DiagnosisPublic | JSONResponse:
    """Diagnose a record (JSON, CSV, NPZ or MCAP body); larger than the sync limit, it becomes a job (202)."""
    if engine.repo.machine(machine_id) is None:
        raise NotFound(f"machine {machine_id!r} is not registered")
    limit = engine.settings.sync_max_bytes
    spool = tempfile.SpooledTemporaryFile(max_size=limit)  # noqa: SIM115 - closed below
    try:
        size = 0
        async for chunk in request.stream():
            size += len(chunk)
            spool.write(chunk)
        if size == 0:
            raise RecordFormatError("the request body is empty: send a record (JSON, CSV, NPZ or MCAP)")
        engine.metrics.ingest_bytes.inc(size)
        spool.seek(0)
        if size > limit:
            sha, stored = engine.blobs.put_stream(spool, limit=engine.settings.max_upload_bytes)
            engine.repo.add_upload(sha, stored)
            batch_id = new_id("batch")
            (job_id,) = engine.repo.create_batch(batch_id, machine_id, [("request-body", sha, stored)], "batch_file")
            accepted = DiagnosisAccepted(job_id=job_id, batch_id=batch_id, status_url=f"/v1/batches/{batch_id}")
            return JSONResponse(status_code=202, content=accepted.model_dump())
        data = spool.read()
    finally:
        spool.close()
    path, rig_toml, info = engine.diagnosis_task(machine_id)
    docs = await engine.run_in_pool(diagnose_in_worker, path, rig_toml, info, data,
                                    engine.settings.max_record_samples, engine.settings.max_record_channels)
    engine.count(docs)
    if len(docs) != 1:
        raise RecordFormatError(f"the body holds {len(docs)} records: send such files to POST /v1/batches")
    diagnosis_id, _ = engine.repo.add_diagnosis(machine_id=machine_id, doc=docs[0])
    row = engine.repo.diagnosis(diagnosis_id)
    return DiagnosisPublic(id=diagnosis_id, machine_id=machine_id, created=row["created"] if row else 0.0,
                           diagnosis=docs[0], report_url=f"/v1/diagnoses/{diagnosis_id}/report")


@router.get("/{machine_id}/diagnoses", response_model=Page[DiagnosisSummary])
def list_diagnoses(machine_id: str, engine: EngineDep,
                   since: Annotated[float | None, Query(description="unix time, s")] = None,
                   until: Annotated[float | None, Query(description="unix time, s")] = None,
                   limit: Annotated[int, Query(ge=1, le=10_000)] = 1000) -> Page[DiagnosisSummary]:
    if engine.repo.machine(machine_id) is None:
        raise NotFound(f"machine {machine_id!r} is not registered")
    rows = [DiagnosisSummary(**r) for r in engine.repo.diagnoses(machine_id, since=since, until=until, limit=limit)]
    return Page(data=rows, count=len(rows))
