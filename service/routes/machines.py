"""Machines: register (JSON or TOML), list, get, replace (PUT), change (PATCH), delete; their metadata and
measurement points; their library; their diagnoses (post a record; the trend); their history plots
(trend, Bode, polar).

Bodies are read on the event loop (they arrive from the network); everything else (SQLite, the blob
store, parsing a rig) runs in the thread pool, and diagnoses in the worker processes, so one slow
request never holds up another.
"""

from __future__ import annotations

import json
import tomllib
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Path, Query, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ValidationError

from diagnostics.errors import LibraryFormatError, RecordFormatError
from diagnostics.machine import MachineContext
from service.deps import EngineDep, require_api_key
from service.engine import Engine
from service.exceptions import BodyTooLarge, Conflict, LibraryNotReady, NotFound
from service.plots import machine_plot
from service.routes.diagnoses import PlotFormat, plot_response
from service.schemas import (
    ERRORS,
    MACHINE_ID_PATTERN,
    RECORD_BODIES,
    TOML_QUERY,
    DiagnosisAccepted,
    DiagnosisPublic,
    DiagnosisSummary,
    LibraryPublic,
    MachineCreate,
    MachinePatch,
    MachinePublic,
    MachineUpdate,
    Page,
)
from service.storage import new_id
from service.worker import diagnose_in_worker, split_plots
from simulator.config import RigConfig, format_validation_error, parse_toml
from simulator.errors import ModelError
from simulator.examples import load_rig

__all__ = ["router"]

router = APIRouter(prefix="/v1/machines", tags=["machines"], dependencies=[Depends(require_api_key)], responses=ERRORS)

MAX_MACHINE_BYTES = 2 << 20
"""A machine's body (its rig) is small; anything larger is refused before it is parsed."""
FLUSH_BYTES = 1 << 20
TOML_TYPES = ("application/toml", "text/toml")
MachineIdPath = Annotated[str, Path(description="the machine's id", max_length=64, examples=["paper"])]
IdQuery = Annotated[str | None, Query(description=TOML_QUERY + "the machine's id", pattern=MACHINE_ID_PATTERN)]
OrderQuery = Annotated[Literal["asc", "desc"], Query(description="asc: the oldest of the range first (up to limit); "
                                                               "desc: the newest first")]
NameQuery = Annotated[str | None, Query(description=TOML_QUERY + "a readable name", max_length=200)]


def _body_schema(model: type[BaseModel]) -> dict[str, Any]:
    return {"requestBody": {"required": True, "content": {
        "application/json": {"schema": model.model_json_schema()},
        "application/toml": {"schema": {"type": "string", "description": "the rig file (TOML)"}}}}}


def _public(engine: Engine, row: dict) -> MachinePublic:
    state = engine.library_state(row["rig_hash"])
    library = None if state["status"] == "missing" else LibraryPublic(**state)
    try:
        rig_name = str(tomllib.loads(row["rig_toml"]).get("name", ""))
    except tomllib.TOMLDecodeError:
        rig_name = ""
    return MachinePublic(id=row["id"], name=row["name"], rig_name=rig_name, rig_hash=row["rig_hash"],
                         rig_toml=row["rig_toml"], created=row["created"], updated=row["updated"], library=library,
                         metadata=json.loads(row.get("metadata") or "null") or {})


def _metadata(doc: Any) -> dict[str, Any] | None:
    """Machine metadata validated as the diagnosis reads it (422 with the field's reason), in its stored form."""
    if doc is None:
        return None
    return MachineContext.from_mapping(doc, source="machine metadata").to_mapping()


def _rig(body: BaseModel, *, required: bool = True) -> RigConfig | None:
    rig, rig_toml, rig_config = (getattr(body, k) for k in ("rig", "rig_toml", "rig_config"))
    given = sum(x is not None for x in (rig, rig_toml, rig_config))
    if given > 1 or (required and given == 0):
        raise ModelError("give exactly one of rig (a bundled name), rig_toml or rig_config")
    if rig is not None:
        if rig != "paper":
            raise ModelError(f"rig={rig!r} is not a bundled rig (bundled: paper)")
        return load_rig("paper")
    if rig_toml is not None:
        return RigConfig.from_toml_text(rig_toml, source="rig_toml")
    if rig_config is not None:
        return RigConfig.from_mapping(rig_config, source="rig_config")
    return None


async def _read(request: Request) -> bytes:
    body = bytearray()
    async for chunk in request.stream():
        body += chunk
        if len(body) > MAX_MACHINE_BYTES:
            raise BodyTooLarge(f"a machine's body is limited to {MAX_MACHINE_BYTES} bytes")
    return bytes(body)


def _parse(model: type[BaseModel], raw: bytes, content_type: str, query: dict[str, str | None]) -> Any:
    """The body as ``model``: JSON, or a TOML rig with the other fields from the query; 422 with the reason."""
    toml = content_type.split(";")[0].strip().lower() in TOML_TYPES
    given = {k: v for k, v in query.items() if v is not None}
    try:
        if toml:
            text = raw.decode("utf-8", errors="replace")
            doc = parse_toml(text, source="rig_toml")
            if isinstance(doc.get("machine"), dict):  # the machine's metadata beside its rig
                metadata = doc.pop("machine")
                return model.model_validate({**given, "rig_config": doc, "metadata": metadata})
            return model.model_validate({**given, "rig_toml": text})
        if given:
            raise ModelError(f"query parameters {sorted(given)} apply to TOML bodies only (Content-Type: "
                             "application/toml); a JSON body carries them itself")
        if not raw.strip():
            raise ModelError("the request body is empty: send the machine as JSON or its rig as TOML")
        return model.model_validate_json(raw)
    except ValidationError as exc:
        raise ModelError(f"invalid machine: {format_validation_error(exc)}") from None


@router.get("", response_model=Page[MachinePublic])
def list_machines(engine: EngineDep) -> Page[MachinePublic]:
    rows = [_public(engine, r) for r in engine.repo.machines()]
    return Page(data=rows, count=len(rows))


@router.post("", status_code=status.HTTP_201_CREATED, response_model=MachinePublic,
             openapi_extra=_body_schema(MachineCreate))
async def create_machine(request: Request, engine: EngineDep, id: IdQuery = None,  # noqa: A002 - the API's name
                         name: NameQuery = None) -> MachinePublic:
    """Register a machine; its library is built as a job (or found built for the same rig). 409 if it exists."""
    raw = await _read(request)

    def create() -> MachinePublic:
        body = _parse(MachineCreate, raw, request.headers.get("content-type", ""), {"id": id, "name": name})
        if engine.repo.machine(body.id) is not None:
            raise Conflict(f"machine {body.id!r} exists already: PUT or PATCH /v1/machines/{body.id} changes it")
        rig = _rig(body)
        assert rig is not None
        metadata = _metadata(body.metadata)
        row = engine.create_machine(body.id, body.name or body.id, rig)
        if metadata is not None:
            row = engine.repo.set_machine_metadata(body.id, metadata) or row
        return _public(engine, row)

    return await run_in_threadpool(create)


@router.get("/{machine_id}", response_model=MachinePublic)
def get_machine(machine_id: MachineIdPath, engine: EngineDep) -> MachinePublic:
    row = engine.repo.machine(machine_id)
    if row is None:
        raise NotFound(f"machine {machine_id!r} is not registered")
    return _public(engine, row)


@router.put("/{machine_id}", response_model=MachinePublic, openapi_extra=_body_schema(MachineUpdate))
async def update_machine(machine_id: MachineIdPath, request: Request, engine: EngineDep,
                         name: NameQuery = None) -> MachinePublic:
    """Replace a machine's name and rig (a changed rig rebuilds its library)."""
    raw = await _read(request)

    def update() -> MachinePublic:
        body = _parse(MachineUpdate, raw, request.headers.get("content-type", ""), {"name": name})
        if body.id is not None and body.id != machine_id:
            raise ModelError(f"id={body.id!r} in the body does not match the path {machine_id!r}")
        if engine.repo.machine(machine_id) is None:
            raise NotFound(f"machine {machine_id!r} is not registered")
        rig = _rig(body)
        assert rig is not None
        metadata = _metadata(body.metadata)
        engine.register_machine(machine_id, body.name or machine_id, rig)
        return _public(engine, engine.repo.set_machine_metadata(machine_id, metadata) or {})

    return await run_in_threadpool(update)


@router.patch("/{machine_id}", response_model=MachinePublic, openapi_extra=_body_schema(MachinePatch))
async def patch_machine(machine_id: MachineIdPath, request: Request, engine: EngineDep,
                        name: NameQuery = None) -> MachinePublic:
    """Change some of a machine's fields: its name, or its rig (which rebuilds the library), or both."""
    raw = await _read(request)

    def patch() -> MachinePublic:
        body = _parse(MachinePatch, raw, request.headers.get("content-type", ""), {"name": name})
        row = engine.repo.machine(machine_id)
        if row is None:
            raise NotFound(f"machine {machine_id!r} is not registered")
        rig = _rig(body, required=False)
        metadata = _metadata(body.metadata)
        if rig is None and body.name is None and metadata is None:
            raise ModelError("nothing to change: give name, metadata, or one of rig, rig_toml, rig_config")
        if rig is not None:
            row = engine.register_machine(machine_id, body.name or row["name"], rig)
        elif body.name is not None:
            row = engine.repo.rename_machine(machine_id, body.name) or row
        if metadata is not None:
            row = engine.repo.set_machine_metadata(machine_id, metadata) or row
        return _public(engine, row)

    return await run_in_threadpool(patch)


@router.delete("/{machine_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_machine(machine_id: MachineIdPath, engine: EngineDep) -> Response:
    """Remove a machine (its stored diagnoses stay); the default machine cannot be deleted (409)."""
    if machine_id == engine.settings.default_machine:
        raise Conflict(f"machine {machine_id!r} is the service's default machine (its library decides readiness): "
                       "set COUPLINGDX_DEFAULT_MACHINE to another machine or to empty first")
    if not engine.repo.delete_machine(machine_id):
        raise NotFound(f"machine {machine_id!r} is not registered")
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get("/{machine_id}/library", response_model=LibraryPublic)
def get_library(machine_id: MachineIdPath, engine: EngineDep) -> LibraryPublic:
    public = get_machine(machine_id, engine)
    if public.library is None:
        raise NotFound(f"machine {machine_id!r} has no library yet")
    return public.library


@router.get("/{machine_id}/metadata")
def get_metadata(machine_id: MachineIdPath, engine: EngineDep) -> dict[str, Any]:
    """The machine's metadata and measurement points (empty if none are registered)."""
    return get_machine(machine_id, engine).metadata


@router.put("/{machine_id}/metadata", openapi_extra={"requestBody": {"required": True, "content": {
    "application/json": {"schema": {"type": "object"}},
    "application/toml": {"schema": {"type": "string", "description": "the metadata as TOML ([[points]], ...)"}}}}})
async def put_metadata(machine_id: MachineIdPath, request: Request, engine: EngineDep) -> dict[str, Any]:
    """Replace the machine's metadata and measurement points (JSON or TOML); 422 with the field's reason."""
    raw = await _read(request)

    def put() -> dict[str, Any]:
        toml = request.headers.get("content-type", "").split(";")[0].strip().lower() in TOML_TYPES
        if toml:
            doc: Any = parse_toml(raw.decode("utf-8", errors="replace"), source="machine metadata")
        else:
            try:
                doc = json.loads(raw or b"null")
            except (json.JSONDecodeError, RecursionError, UnicodeDecodeError) as exc:
                raise ModelError(f"the metadata is not valid JSON: {exc}") from None
        if engine.repo.machine(machine_id) is None:
            raise NotFound(f"machine {machine_id!r} is not registered")
        metadata = _metadata(doc if doc is not None else {})
        return _public(engine, engine.repo.set_machine_metadata(machine_id, metadata) or {}).metadata

    return await run_in_threadpool(put)


@router.get("/{machine_id}/plots/{plot}",
            responses={200: {"content": {"application/json": {}, "image/svg+xml": {}},
                             "description": "the plot's data, or its SVG"}})
def get_machine_plot(machine_id: MachineIdPath, plot: Literal["trend", "bode", "polar"], engine: EngineDep,
                     since: Annotated[float | None, Query(description="from this time on, unix s")] = None,
                     until: Annotated[float | None, Query(description="up to this time, unix s")] = None,
                     limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
                     format: PlotFormat = "json") -> Any:  # noqa: A002 - the query's name
    """The machine's history in a time range (the newest ``limit`` diagnoses): trend of offset and angle with
    their 95 % intervals and of the vibration against the ISO zone boundaries; Bode (1X/2X amplitude and
    phase against speed) and polar (1X/2X vectors) per lateral probe. From the points kept with each
    diagnosis: no record is analysed again."""
    if engine.repo.machine(machine_id) is None:
        raise NotFound(f"machine {machine_id!r} is not registered")
    history = engine.repo.plot_history(machine_id, since=since, until=until, limit=limit)
    return plot_response(machine_plot(history, plot), format, f"{plot} of machine {machine_id}")


@router.post("/{machine_id}/diagnoses", response_model=DiagnosisPublic,
             responses={202: {"model": DiagnosisAccepted, "description": "a body over the sync limit: a job"}},
             openapi_extra={"requestBody": RECORD_BODIES})
async def diagnose_record(machine_id: MachineIdPath, request: Request, engine: EngineDep
                          ) -> DiagnosisPublic | JSONResponse:
    """Diagnose a record (JSON, CSV, NPZ or MCAP body; the format is sniffed); a body larger than the sync
    limit becomes a job (202). A record naming another registered machine is refused (422); one naming an
    unregistered machine is diagnosed as this one, with a warning."""
    def task() -> tuple[str, str, dict[str, Any], dict[str, Any]] | LibraryNotReady:
        try:
            return engine.diagnosis_task(machine_id)  # 404 before the body is read
        except LibraryNotReady as exc:  # a large body is still accepted, as a job that waits for the library
            return exc

    prepared = await run_in_threadpool(task)
    limit = engine.settings.sync_max_bytes
    body, size, writer = bytearray(), 0, None
    try:
        async for chunk in request.stream():
            size += len(chunk)
            body += chunk
            if writer is None and size > limit:  # too large to answer at once: it goes to the store, as a job
                writer = await run_in_threadpool(engine.blobs.writer, limit=engine.settings.max_upload_bytes)
            if writer is not None and len(body) >= FLUSH_BYTES:
                await run_in_threadpool(writer.write, bytes(body))
                body.clear()
        if size == 0:
            raise RecordFormatError("the request body is empty: send a record (JSON, CSV, NPZ or MCAP)")
        if writer is not None:
            await run_in_threadpool(writer.write, bytes(body))
            sha, stored = await run_in_threadpool(writer.commit)
    except BaseException:
        if writer is not None:
            await run_in_threadpool(writer.abort)
        raise
    engine.metrics.ingest_bytes.inc(size)
    if writer is not None:
        def queue() -> DiagnosisAccepted:
            engine.repo.add_upload(sha, stored)
            batch_id = new_id("batch")
            (job_id,) = engine.repo.create_batch(batch_id, machine_id, [("request-body", sha, stored)], "batch_file",
                                                 priority=10, max_attempts=engine.settings.job_max_attempts)
            return DiagnosisAccepted(job_id=job_id, batch_id=batch_id, status_url=f"/v1/batches/{batch_id}")

        accepted = await run_in_threadpool(queue)
        return JSONResponse(status_code=202, content=accepted.model_dump())
    if isinstance(prepared, LibraryNotReady):
        raise prepared
    path, rig_toml, info, metadata = prepared
    try:
        docs = await engine.run_in_pool(diagnose_in_worker, path, rig_toml, info, bytes(body),
                                        engine.settings.max_record_samples, engine.settings.max_record_channels,
                                        metadata)
    except LibraryFormatError:
        raise await run_in_threadpool(engine.library_unreadable, machine_id, path) from None
    if len(docs) != 1:
        raise RecordFormatError(f"the body holds {len(docs)} records: send such files to POST /v1/batches")
    diagnosis_id, row = await run_in_threadpool(engine.store_record_diagnosis, machine_id, docs[0])
    return DiagnosisPublic(id=diagnosis_id, machine_id=machine_id, created=row.get("created", 0.0),
                           diagnosis=row.get("doc") or split_plots(docs[0])[0],
                           report_url=f"/v1/diagnoses/{diagnosis_id}/report")


@router.get("/{machine_id}/diagnoses", response_model=Page[DiagnosisSummary])
def list_diagnoses(machine_id: MachineIdPath, engine: EngineDep,
                   since: Annotated[float | None, Query(description="from this time on, unix s")] = None,
                   until: Annotated[float | None, Query(description="up to this time, unix s")] = None,
                   limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
                   order: OrderQuery = "asc") -> Page[DiagnosisSummary]:
    """A machine's diagnoses in a time range: the trend (offset, angle with 95 % bounds, zone, verdict)."""
    if engine.repo.machine(machine_id) is None:
        raise NotFound(f"machine {machine_id!r} is not registered")
    rows = [DiagnosisSummary(**r) for r in engine.repo.diagnoses(machine_id, since=since, until=until, limit=limit,
                                                                  newest=order == "desc")]
    return Page(data=rows, count=len(rows))
