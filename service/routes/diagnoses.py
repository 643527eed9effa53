"""Stored diagnoses: GET one (JSON), its HTML report (rendered once, then served from the database) and its
plots (orbit, centreline, waveform) as JSON data or SVG."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query
from fastapi.responses import HTMLResponse, Response

from service.deps import EngineDep, require_api_key
from service.exceptions import NotFound
from service.plots import diagnosis_plot, stacked_svg, svg_of
from service.schemas import ERRORS, DiagnosisPublic

__all__ = ["router"]

router = APIRouter(prefix="/v1/diagnoses", tags=["diagnoses"], dependencies=[Depends(require_api_key)],
                   responses=ERRORS)


@router.get("/{diagnosis_id}", response_model=DiagnosisPublic)
def get_diagnosis(diagnosis_id: str, engine: EngineDep) -> DiagnosisPublic:
    row = engine.repo.diagnosis(diagnosis_id)
    if row is None:
        raise NotFound(f"diagnosis {diagnosis_id!r} does not exist")
    return DiagnosisPublic(id=row["id"], machine_id=row["machine_id"], created=row["created"], diagnosis=row["doc"],
                           report_url=f"/v1/diagnoses/{diagnosis_id}/report")


@router.get("/{diagnosis_id}/report", response_class=HTMLResponse,
            responses={200: {"content": {"text/html": {"schema": {"type": "string"}}},
                             "description": "the report page (self-contained: inline SVG plots)"}})
async def get_report(diagnosis_id: str, engine: EngineDep) -> HTMLResponse:
    """The diagnosis as a page: orbits, shaft centreline, the machine's trend, Bode and polar plots up to this
    diagnosis, waveforms, then the verdict, sizes, order spectra against the matched model, evidence and ISO
    zones. Rendered on first request (tens of milliseconds, in a worker), stored, then served as it is: a
    report does not change."""
    page = await engine.report(diagnosis_id)
    if page is None:
        raise NotFound(f"diagnosis {diagnosis_id!r} does not exist")
    return HTMLResponse(page, headers={"Cache-Control": "private, max-age=86400, immutable"})


PlotFormat = Annotated[Literal["json", "svg"], Query(description="json: the plot's data (SI); svg: drawn")]


def plot_response(data: dict[str, Any], format: str, title: str) -> Any:  # noqa: A002 - the query's name
    if format == "svg":
        return Response(stacked_svg(svg_of(data), title), media_type="image/svg+xml")
    return data


@router.get("/{diagnosis_id}/plots/{plot}",
            responses={200: {"content": {"application/json": {}, "image/svg+xml": {}},
                             "description": "the plot's data, or its SVG"}})
def get_plot(diagnosis_id: str, plot: Literal["orbit", "centreline", "waveform"], engine: EngineDep,
             format: PlotFormat = "json") -> Any:  # noqa: A002
    """A diagnosis' orbit (per XY probe pair: unfiltered and 1X/2X filtered, keyphasor marks, whirl direction),
    shaft centreline (against the reference gaps, with the clearance circle when known) or waveform (with the
    keyphasor), from the plot data kept with the diagnosis."""
    if engine.repo.diagnosis(diagnosis_id) is None:
        raise NotFound(f"diagnosis {diagnosis_id!r} does not exist")
    plots = engine.repo.plots(diagnosis_id)
    if plots is None:
        raise NotFound(f"diagnosis {diagnosis_id!r} has no plot data (it was made before plots were kept)")
    return plot_response(diagnosis_plot(plots, plot), format, f"{plot} of diagnosis {diagnosis_id}")
