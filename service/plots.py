"""The engineer's plots as JSON data and as SVG: per diagnosis (orbit, centreline, waveform, from the plot data
kept with it) and per machine over time (trend, Bode, polar, from the history points kept with each diagnosis).

The data are `diagnostics.plots`' (SI units; see its docstring for the frame, the whirl and the phases);
the SVGs draw them in the units engineers read (um, mm, mrad, degrees, rpm). Nothing here analyses a record.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from service.svg import COLORS, Axes

__all__ = ["DIAGNOSIS_PLOTS", "MACHINE_PLOTS", "diagnosis_plot", "machine_plot", "stacked_svg", "svg_of"]

DiagnosisPlot = Literal["orbit", "centreline", "waveform"]
MachinePlot = Literal["trend", "bode", "polar"]
DIAGNOSIS_PLOTS: tuple[str, ...] = ("orbit", "centreline", "waveform")
MACHINE_PLOTS: tuple[str, ...] = ("trend", "bode", "polar")
UM = 1e6
BODE_MIN_SPEED_SPAN = 0.01
"""A Bode plot is drawn against speed when the speeds span at least this fraction of the highest, else
against time (a machine at constant speed: the amplitude and phase over its history)."""


def diagnosis_plot(plots: dict[str, Any], kind: str) -> dict[str, Any]:
    """One per-diagnosis plot's data (`DIAGNOSIS_PLOTS`)."""
    common = {"speed_hz": plots.get("speed_hz"), "phase_known": plots.get("phase_known"),
              "rotation": plots.get("rotation")}
    if kind == "waveform":
        return {"plot": kind, **common, **(plots.get("waveform") or {"t_s": [], "channels": [], "keyphasor_t_s": []})}
    return {"plot": kind, **common, "pairs": plots.get(kind, [])}


def machine_plot(history: list[dict[str, Any]], kind: str) -> dict[str, Any]:
    """One machine-history plot's data (`MACHINE_PLOTS`) from its diagnoses' history points, oldest first."""
    ids = [h["id"] for h in history]
    created = [h["created"] for h in history]
    if kind == "trend":
        def series(key: str) -> dict[str, list[float | None]]:
            return {b: [(h.get(key) or {}).get(b) for h in history] for b in ("estimate", "low", "high")}

        boundaries = next((h["boundaries_m"] for h in reversed(history) if h.get("boundaries_m")), None)
        return {"plot": kind, "ids": ids, "created": created, "offset_m": series("offset_m"),
                "angle_rad": series("angle_rad"), "pk_pk_m": [h.get("pk_pk_m") for h in history],
                "zone": [h.get("zone") for h in history], "condition": [h.get("condition") for h in history],
                "iso_boundaries_m": boundaries,
                "bands": "95 % intervals of the estimates; ISO 7919-3 / 20816 zone boundaries on peak-to-peak"}
    channels: dict[str, dict[str, Any]] = {}
    for k, h in enumerate(history):
        for name, entry in (h.get("orders") or {}).items():
            empty = {o: {"amplitude": [], "phase_rad": []} for o in ("1X", "2X")}
            ch = channels.setdefault(name, {"kind": entry.get("kind"), "station": entry.get("station"), "index": [],
                                            **empty})
            ch["index"].append(k)
            for order in ("1X", "2X"):
                value = entry.get(order) or {}
                ch[order]["amplitude"].append(value.get("amplitude"))
                ch[order]["phase_rad"].append(value.get("phase_rad"))
    for ch in channels.values():
        ch["created"] = [created[i] for i in ch["index"]]
        ch["speed_hz"] = [history[i].get("speed_hz") for i in ch["index"]]
        ch["phase_known"] = [history[i].get("phase_known") for i in ch["index"]]
        ch["ids"] = [ids[i] for i in ch["index"]]
        del ch["index"]
    return {"plot": kind, "ids": ids, "created": created, "channels": channels,
            "phase": "order k reads Re(A exp(i k phi)): a lag of theta behind the keyphasor reads -theta; "
                     "phases are meaningful only where phase_known"}


# --- SVG ---

def _orbit_svgs(data: dict[str, Any]) -> list[str]:
    out = []
    for pair in data["pairs"]:
        ax = Axes(title=f"orbit, station {pair['station']} ({' / '.join(pair['probes'])})", xlabel="y (horizontal), um",
                  ylabel="x (vertical), um", equal=True, plot_id=f"orbit-{pair['station']}")
        one = pair["filtered"]["1X"]
        ax.note(f"1X whirl {one['whirl']} ({one['sense'].replace('_', ' ')}; rotation "
                f"{pair['rotation'].replace('_', ' ')}); 1X {2 * one['semi_major_m'] * UM:.3g} um pk-pk major")
        u = pair["unfiltered"]
        ax.line([y * UM for y in u["y_m"]], [x * UM for x in u["x_m"]], color="#999", width=0.8, label="unfiltered")
        for color, order in ((COLORS[0], "1X"), (COLORS[1], "2X")):
            f = pair["filtered"][order]
            ax.line([y * UM for y in f["y_m"]], [x * UM for x in f["x_m"]], color=color, label=f"{order} filtered")
            ax.markers([f["phase0_m"]["y_m"] * UM], [f["phase0_m"]["x_m"] * UM], color=color, r=2.5)
        marks = pair["keyphasor"]
        ax.markers([m["y_m"] * UM for m in marks], [m["x_m"] * UM for m in marks], color="#000", r=3.5,
                   filled=False, label="keyphasor" if marks else None)
        out.append(ax.svg())
    return out


def _centreline_svgs(data: dict[str, Any]) -> list[str]:
    out = []
    for pair in data["pairs"]:
        ax = Axes(title=f"shaft centreline, station {pair['station']}", xlabel="y (horizontal), um",
                  ylabel="x (vertical), um", equal=True, plot_id=f"centreline-{pair['station']}")
        ax.note("against the slow-roll reference gaps" if pair["referenced"] else
                "unreferenced: the raw static readings (no reference gaps)")
        if pair.get("clearance_m") and pair.get("clearance_centre_m"):
            c = pair["clearance_centre_m"]
            ax.circle(c["y_m"] * UM, c["x_m"] * UM, pair["clearance_m"] / 2 * UM, label="bearing clearance")
        if pair["referenced"]:
            ax.markers([0.0], [0.0], color="#888", filled=False, label="slow roll")
        ax.markers([pair["y_m"] * UM], [pair["x_m"] * UM], color=COLORS[1], r=4, label="this record")
        out.append(ax.svg())
    return out


def _waveform_svgs(data: dict[str, Any]) -> list[str]:
    out = []
    t0 = data["t_s"][0] if data["t_s"] else 0.0
    ms = [(t - t0) * 1e3 for t in data["t_s"]]
    for k, ch in enumerate(data["channels"]):
        scale, unit = (UM, "um") if ch["kind"].startswith("lateral") else (1e6, "urad") \
            if ch["kind"] == "torsional" else (1.0, "V")
        ax = Axes(title=f"waveform {ch['name']} ({ch['kind']})", xlabel="time, ms", ylabel=unit, width=540,
                  height=170, plot_id=f"waveform-{k}")
        ax.line(ms, [v * scale for v in ch["samples"]], color=COLORS[k % len(COLORS)])
        ys = [v * scale for v in ch["samples"]]
        if ys and data["keyphasor_t_s"]:
            top = max(ys)
            ax.markers([(t - t0) * 1e3 for t in data["keyphasor_t_s"]], [top] * len(data["keyphasor_t_s"]),
                       color="#000", r=3, filled=False, label="keyphasor")
        out.append(ax.svg())
    return out


def _trend_svgs(data: dict[str, Any]) -> list[str]:
    t = data["created"]
    out = []
    for key, scale, unit, title in (("offset_m", 1e3, "mm", "offset"), ("angle_rad", 1e3, "mrad", "angle")):
        s = data[key]
        ax = Axes(title=f"{title} trend with 95 % interval", xlabel="time (UTC)", ylabel=unit, width=540, height=220,
                  time_axis=True, plot_id=f"trend-{title}")

        def scaled(vals: list[float | None], scale: float = scale) -> list[float | None]:
            return [None if v is None else v * scale for v in vals]

        ax.band(t, scaled(s["low"]), scaled(s["high"]), color=COLORS[0], label="95 % interval")
        ax.line(t, scaled(s["estimate"]), color=COLORS[0], label="estimate")
        ax.markers(t, scaled(s["estimate"]), color=COLORS[0], r=2)
        out.append(ax.svg())
    ax = Axes(title="vibration peak-to-peak with ISO zone boundaries", xlabel="time (UTC)", ylabel="um pk-pk",
              width=540, height=220, time_axis=True, plot_id="trend-pkpk")
    ax.line(t, [None if v is None else v * UM for v in data["pk_pk_m"]], color=COLORS[2], label="worst probe")
    ax.markers(t, [None if v is None else v * UM for v in data["pk_pk_m"]], color=COLORS[2], r=2)
    for name, value in (data["iso_boundaries_m"] or {}).items():
        ax.hline(value * UM, color="#c33" if name == "C/D" else "#e90" if name == "B/C" else "#6a6", label=name)
    out.append(ax.svg())
    return out


def _lateral_channels(data: dict[str, Any], limit: int = 6) -> list[tuple[str, dict[str, Any]]]:
    return [(n, c) for n, c in data["channels"].items() if (c["kind"] or "").startswith("lateral")][:limit]


def _bode_svgs(data: dict[str, Any]) -> list[str]:
    out = []
    for k, (name, ch) in enumerate(_lateral_channels(data)):
        rpm = [None if s is None else s * 60 for s in ch["speed_hz"]]
        known = [r for r in rpm if r is not None]
        by_time = not known or max(known) - min(known) < BODE_MIN_SPEED_SPAN * max(known)
        x, xlabel = (ch["created"], "time (UTC)") if by_time else (rpm, "speed, rpm")
        amp = Axes(title=f"Bode {name}: amplitude", xlabel=xlabel, ylabel="um", width=360, height=200,
                   time_axis=by_time, plot_id=f"bode-amp-{k}")
        ph = Axes(title=f"Bode {name}: phase", xlabel=xlabel, ylabel="deg", width=360, height=200,
                  time_axis=by_time, plot_id=f"bode-phase-{k}")
        if by_time:
            amp.note("against time: the speed hardly changed over these diagnoses")
        for color, order in ((COLORS[0], "1X"), (COLORS[1], "2X")):
            a = [None if v is None else v * UM for v in ch[order]["amplitude"]]
            p = [None if v is None or not known else math.degrees(v)
                 for v, known in zip(ch[order]["phase_rad"], ch["phase_known"], strict=True)]
            amp.markers(x, a, color=color, r=2.5, label=order)
            ph.markers(x, p, color=color, r=2.5, label=order)
        out += [amp.svg(), ph.svg()]
    return out


def _polar_svgs(data: dict[str, Any]) -> list[str]:
    out = []
    for k, (name, ch) in enumerate(_lateral_channels(data)):
        ax = Axes(title=f"polar {name} (phase from the keyphasor)", xlabel="um (0 deg to the right)", ylabel="um",
                  equal=True, plot_id=f"polar-{k}")
        biggest = max((v for o in ("1X", "2X") for v in ch[o]["amplitude"] if v is not None), default=0.0) * UM
        if biggest > 0:
            ax.circle(0.0, 0.0, biggest, color="#ccc", dash=None)
            ax.circle(0.0, 0.0, biggest / 2, color="#ddd", dash=None)
        for color, order in ((COLORS[0], "1X"), (COLORS[1], "2X")):
            pts = [(a * UM * math.cos(p), a * UM * math.sin(p))
                   for a, p, known in zip(ch[order]["amplitude"], ch[order]["phase_rad"], ch["phase_known"],
                                          strict=True) if a is not None and p is not None and known]
            ax.line([x for x, _ in pts], [y for _, y in pts], color=color, width=0.8, label=order)
            ax.markers([x for x, _ in pts], [y for _, y in pts], color=color, r=2.5)
        if not any(ch["phase_known"]):
            ax.note("no keyphasor in these records: no phase")
        out.append(ax.svg())
    return out


_SVG = {"orbit": _orbit_svgs, "centreline": _centreline_svgs, "waveform": _waveform_svgs, "trend": _trend_svgs,
        "bode": _bode_svgs, "polar": _polar_svgs}


def svg_of(data: dict[str, Any]) -> list[str]:
    """The SVG charts of one plot's data (`diagnosis_plot` or `machine_plot`)."""
    return _SVG[data["plot"]](data)


def stacked_svg(charts: list[str], title: str) -> str:
    """The charts one under the other in one SVG document (``?format=svg``)."""
    import html
    import re

    parts, y, width = [], 0, 0
    for chart in charts:
        w, h = (int(v) for v in re.search(r'width="(\d+)" height="(\d+)"', chart).groups())  # type: ignore[union-attr]
        parts.append(chart.replace("<svg ", f'<svg x="0" y="{y}" ', 1))
        y, width = y + h, max(width, w)
    if not parts:
        empty = f'<text x="10" y="20" font-family="sans-serif">{html.escape(title)}: no data</text>'
        parts, y, width = [empty], 30, 300
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{y}" viewBox="0 0 {width} {y}">'
            f'<title>{html.escape(title)}</title>{"".join(parts)}</svg>')
