"""The HTML report of one diagnosis: plots rendered server-side as inline SVG, so the page works offline.

First what a vibration engineer opens: the orbit of each XY probe pair, the shaft centreline, the waveform
(from the plot data kept with the diagnosis), the machine's Bode and polar plots of 1X/2X and the trend of
offset and angle with their 95 % intervals and of the vibration against the ISO zones (from the history
points of its diagnoses up to this one; `service.plots`, drawn by `service.svg`); then the verdict's detail.

Drawn by `service.svg` (string building, no plotting library: a page is tens of milliseconds, and a fresh
worker need not import matplotlib) in a diagnosis worker process, once per diagnosis: the service stores the
page (`REPORT_VERSION` names this layout; a stored page of another version is drawn again). The trend
is the machine's diagnoses up to this one, so the page is the same whenever it is opened.
"""

from __future__ import annotations

import html
import re
from datetime import UTC, datetime
from typing import Any

__all__ = ["REPORT_VERSION", "render_report"]

REPORT_VERSION = 3

_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]")


def _visible(text: str) -> str:
    """``text`` with its control characters shown as escapes (U+0000 is no character HTML or SVG may carry)."""
    return _CONTROL.sub(lambda m: m.group().encode("unicode_escape").decode(), text)


def _escape(text: str) -> str:
    return html.escape(_visible(text))


def _spectra_svg(doc: dict[str, Any]) -> str:
    """Order spectra of up to 12 channels (torsion first: most telling), measured against the matched model,
    with twice the noise floor; log scale (nm to mm)."""
    from service.svg import COLORS, Axes

    items = list(doc["harmonics"].items())
    channels = sorted(items, key=lambda kv: kv[1]["kind"] != "torsional")[:12]
    charts = []
    for k, (name, h) in enumerate(channels):
        unit = "um" if h["kind"].startswith("lateral") else "urad"
        orders = h["orders"]
        ax = Axes(title=_visible(name), xlabel="order", ylabel=unit, width=300, height=190, log_y=True,
                  plot_id=f"spectrum-{k}")
        ax.bars([o - 0.18 for o in orders], [a * 1e6 for a in h["amplitude"]], width=0.36, color=COLORS[0],
                label="measured" if k == 0 else None)
        ax.bars([o + 0.18 for o in orders], [a * 1e6 for a in h.get("model_amplitude", [0.0] * len(orders))],
                width=0.36, color=COLORS[3], label="matched model" if k == 0 else None)
        ax.line(orders, [2 * s * 1e6 for s in h["noise_floor"]], color="#000", dash="2 2", width=1.0,
                label="2 x noise floor" if k == 0 else None)
        charts.append(ax.svg())
    return "".join(charts)


def _summary_history(trend: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Trend summaries (the diagnoses' table) in the shape of history points, for diagnoses kept before
    their history points were (offset and angle with their bounds; no vibration level)."""
    return [{"id": r["id"], "created": r["created"],
             "offset_m": {"estimate": r["offset_m"], "low": r.get("offset_low_m"), "high": r.get("offset_high_m")},
             "angle_rad": {"estimate": r["angle_rad"], "low": r.get("angle_low_rad"),
                           "high": r.get("angle_high_rad")}, "zone": r.get("zone")} for r in trend]


def _table(rows: list[list[str]], header: list[str]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _engineer_plots(plots: dict[str, Any] | None, history: list[dict[str, Any]]) -> dict[str, str]:
    from service.plots import diagnosis_plot, machine_plot, svg_of

    out = {}
    for kind in ("orbit", "centreline", "waveform"):
        charts = svg_of(diagnosis_plot(plots, kind)) if plots else []
        out[kind] = "".join(charts) or "<p>no plot data kept with this diagnosis (or no probe pair)</p>"
    for kind in ("trend", "bode", "polar"):
        charts = svg_of(machine_plot(history, kind)) if history else []
        out[kind] = "".join(charts) or "<p>no history points</p>"
    return out


def render_report(diagnosis: dict[str, Any], machine: dict[str, Any], trend: list[dict[str, Any]],
                  plots: dict[str, Any] | None = None, history: list[dict[str, Any]] | None = None) -> str:
    """The report page of a stored diagnosis (its row, with ``doc``): ``plots`` its plot data, ``history`` the
    history points of its machine's diagnoses up to it (oldest first); ``trend`` the summaries, drawn when
    there is no history (diagnoses from before plot data was kept)."""
    doc = diagnosis["doc"]
    history = history or _summary_history(trend)
    engineer = _engineer_plots(plots, history)
    trend_html = engineer["trend"]
    e = _escape
    verdict = doc["condition"].replace("_", " ")
    probs = _table([[e(k), f"{v:.3f}"] for k, v in sorted(doc["probabilities"].items(), key=lambda i: -i[1])],
                   ["condition", "probability"])
    o, a, lim = doc["offset_m"], doc["angle_rad"], doc["detection_limit"]

    def fmt(x: float | None, scale: float) -> str:
        return "-" if x is None else f"{x * scale:.4g}"

    sizes = _table([["offset, mm", fmt(o["estimate"], 1e3), f"{fmt(o['low'], 1e3)} to {fmt(o['high'], 1e3)}",
                     fmt(lim["offset_m"], 1e3)],
                    ["angle, mrad", fmt(a["estimate"], 1e3), f"{fmt(a['low'], 1e3)} to {fmt(a['high'], 1e3)}",
                     fmt(lim["angle_rad"], 1e3)]], ["", "estimate", "95 % interval", "detection limit"])
    harmonics = _table([[e(name), e(h["kind"])] + [f"{v * 1e6:.3g}" for v in h["amplitude"]]
                        for name, h in doc["harmonics"].items()],
                       ["channel", "kind"] + [f"{k}X" for k in range(len(next(iter(doc["harmonics"].values()))
                                                                           ["amplitude"]))])
    evidence = _table([[e(x["rule"]), e(x["channel"] or ""), e(x["supports"]), e(x["note"])] for x in doc["evidence"]],
                      ["rule", "channel", "supports", "observation"])
    sev = doc["severity"]
    zones = _table([[e(ch), f"<span class='zone zone-{z}'>{z}</span>"] for ch, z in sev["zones"].items()],
                   ["probe", "zone"]) if sev["zones"] else "<p>no lateral probes</p>"
    bounds = sev["boundaries_m"]
    warnings = "".join(f"<li>{e(w)}</li>" for w in doc["warnings"]) or "<li>none</li>"
    speed = doc["speed_hz"]
    created = datetime.fromtimestamp(diagnosis["created"], UTC).isoformat(timespec="seconds")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>couplingdx report {e(diagnosis['id'])}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 1.5em 2em; color: #222; }}
h1 {{ font-size: 1.4em; }} h2 {{ font-size: 1.1em; margin-top: 1.4em; border-bottom: 1px solid #ddd; }}
table {{ border-collapse: collapse; font-size: 0.85em; margin: 0.4em 0; }}
td, th {{ border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: right; }}
th {{ background: #f3f3f3; }} td:first-child, th:first-child {{ text-align: left; }}
.verdict {{ font-size: 1.3em; font-weight: bold; }}
.zone {{ padding: 0 0.5em; border-radius: 3px; }} .zone-A {{ background: #b7e4b7; }} .zone-B {{ background: #e8f0a0; }}
.zone-C {{ background: #f6c88a; }} .zone-D {{ background: #f19a9a; }}
.plots {{ display: flex; flex-wrap: wrap; gap: 0.6em; }}
</style></head><body>
<h1>Gear-coupling diagnosis: machine {e(machine['id'])} ({e(machine['name'])})</h1>
<p class="verdict" id="verdict">{e(verdict)} &mdash; confidence {doc['confidence']:.2f}</p>
<p>diagnosis {e(diagnosis['id'])}, {created}; speed {speed['value'] * 60:.1f} rpm ({e(speed['source'])});
library {e(str(doc['library'].get('rig', '')))} ({e(str(doc['library'].get('rig_hash', '')))})</p>
<h2>Orbits (unfiltered, 1X and 2X filtered)</h2><div class="plots">{engineer['orbit']}</div>
<h2>Shaft centreline</h2><div class="plots">{engineer['centreline']}</div>
<h2>Trend (this machine's diagnoses up to this one)</h2><div class="plots">{trend_html}</div>
<h2>Bode (1X, 2X) over the machine's history</h2><div class="plots">{engineer['bode']}</div>
<h2>Polar (1X, 2X) over the machine's history</h2><div class="plots">{engineer['polar']}</div>
<h2>Waveforms with the keyphasor</h2><div class="plots">{engineer['waveform']}</div>
<h2>Probabilities</h2>{probs}
<h2>Misalignment size</h2>{sizes}
<h2>Warnings</h2><ul>{warnings}</ul>
<h2>Order spectra (measured against the matched model)</h2>{_spectra_svg(doc)}
<h2>Harmonics (lateral um, torsional urad)</h2>{harmonics}
<h2>Evidence</h2>{evidence}
<h2>Severity (ISO 7919-3 / 20816, peak-to-peak)</h2>
<p>worst: zone {e(str(sev['zone']))} at {e(str(sev['channel']))}; boundaries A/B {bounds['A/B'] * 1e6:.0f} um,
B/C {bounds['B/C'] * 1e6:.0f} um, C/D {bounds['C/D'] * 1e6:.0f} um</p>{zones}
</body></html>"""
