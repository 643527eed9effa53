"""Benchmark: the engineer's plots and the report (issue 16), on the service over loopback.

Run: ``python bench/plots.py`` (``--records N``, default 60). It starts ``couplingdx serve --dev`` on a
temporary data directory and library cache (a small library: 2900-3100 rpm, no misalignment grid), registers
a machine whose measurement points read gap volts (7.87 V/mm, reference gaps, a bearing clearance), posts N
plain-named CSV exports (8 lateral probes, 2 torsional, a keyphasor; 2 s at 8 kHz) and then measures:

- the report of the newest diagnosis: its first request (rendered in a worker, with N history points) and
  20 more (stored): p50 and max;
- each per-diagnosis plot (orbit, centreline, waveform) and each machine-history plot (trend, Bode, polar
  over the N diagnoses), JSON and SVG: 20 requests each, p50;
- in the process, on one record: what computing the plot data adds to a diagnosis (median of 5, ratio),
  and the report's drawing split into the order spectra and the engineer's plots (both hand-written SVG).
Targets (issue 16): report p50 <= 300 ms once rendered, <= 1.5 s first render; history plots on request
within the same 300 ms.
"""

from __future__ import annotations

import argparse
import io
import math
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from simulator.config import Misalignment, OperatingPoint  # noqa: E402
from simulator.examples import reference_rig  # noqa: E402
from simulator.sensors import NoiseSpec, SensorLayout, synthesize_record  # noqa: E402

SENSITIVITY_V_PER_MM = 7.87


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _record(seed: int, offset_m: float):
    rig = reference_rig()
    op = OperatingPoint(speed_hz=50.0 + 0.2 * math.sin(seed), misalignment=Misalignment(offset_m=offset_m,
                                                                                        angle_rad=2e-3))
    rec, _ = synthesize_record(rig, op, SensorLayout.full(rig), sample_rate_hz=8000.0, duration_s=2.0,
                               noise=NoiseSpec(0.2e-6, 1e-6), rng=np.random.default_rng(seed), machine_id="k101")
    return rec


def _points(rec) -> list[dict]:
    points = []
    for c in rec.channels:
        doc = {"name": c.name, "tags": [f"K101-{c.name.upper()}"], "kind": c.kind, "station": c.station}
        if c.probe_angle_rad is not None:
            doc["probe_angle_deg"] = math.degrees(c.probe_angle_rad)
        if c.kind.startswith("lateral"):
            doc.update(sensitivity_v_per_mm=SENSITIVITY_V_PER_MM, reference_gap_v=-9.0)
        else:
            doc["unit"] = "V" if c.kind == "keyphasor" else "rad"
        points.append(doc)
    return points


def _csv(rec) -> bytes:
    t = np.arange(rec.n_samples) / rec.sample_rate_hz
    cols = [t] + [c.samples * SENSITIVITY_V_PER_MM * 1e3 - 9.0 if c.kind.startswith("lateral") else c.samples
                  for c in rec.channels]
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack(cols), delimiter=",", comments="", fmt="%.10g",
               header="time_s," + ",".join(f"K101-{c.name.upper()}" for c in rec.channels))
    return buf.getvalue().encode()


def _p50(client: httpx.Client, url: str, n: int = 20, **params: str) -> tuple[float, int]:
    times, size = [], 0
    for _ in range(n):
        t0 = time.perf_counter()
        r = client.get(url, params=params)
        times.append(time.perf_counter() - t0)
        r.raise_for_status()
        size = len(r.content)
    return 1e3 * statistics.median(times), size


def _in_process(rec, doc_row: dict, machine: dict, history: list[dict], plots: dict) -> None:
    from threadpoolctl import threadpool_limits

    from diagnostics.machine import MachineContext
    from diagnostics.pipeline import diagnose
    from diagnostics.plots import plot_data
    from service.report import _engineer_plots, _spectra_svg, render_report

    ctx = MachineContext.from_mapping({"points": _points(rec)})
    dx, pl = [], []
    limits = threadpool_limits(limits=1, user_api="blas")  # as in the service's workers
    for _ in range(5):
        t0 = time.perf_counter()
        d = diagnose(rec, None, machine=ctx)
        t1 = time.perf_counter()
        plot_data(rec, d.speed, ctx)
        pl.append(time.perf_counter() - t1)
        dx.append(t1 - t0)
    limits.unregister()
    print("in process (BLAS on one thread, as in a worker): model-free diagnosis "
          f"{1e3 * statistics.median(dx):.0f} ms, its plot data "
          f"{1e3 * statistics.median(pl):.1f} ms (ratio {statistics.median(pl) / statistics.median(dx):.3f})")
    render_report(doc_row, machine, [], plots, history)  # warm
    sp, en, full = [], [], []
    for _ in range(5):
        t0 = time.perf_counter()
        _spectra_svg(doc_row["doc"])
        t1 = time.perf_counter()
        _engineer_plots(plots, history)
        t2 = time.perf_counter()
        render_report(doc_row, machine, [], plots, history)
        t3 = time.perf_counter()
        sp.append(t1 - t0)
        en.append(t2 - t1)
        full.append(t3 - t2)
    print(f"report drawing (warm, median of 5): whole page {1e3 * statistics.median(full):.0f} ms = order spectra "
          f"{1e3 * statistics.median(sp):.0f} ms + orbit/centreline/waveform/trend/Bode/polar (SVG) "
          f"{1e3 * statistics.median(en):.1f} ms with {len(history)} history points")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=60)
    args = parser.parse_args()
    port = _port()
    base = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "COUPLINGDX_LIBRARY_SPEED_RPM": "2900:3100:2", "COUPLINGDX_LIBRARY_OFFSET_MM": "0",
               "COUPLINGDX_LIBRARY_ANGLE_MRAD": "0", "COUPLINGDX_LIBRARY_UNBALANCE_KGM": "0",
               "COUPLINGDX_LIBRARY_BASIS_STEP_RPM": "50", "COUPLINGDX_LOG_JSON": "true",
               "COUPLINGDX_CACHE_DIR": str(Path(tmp) / "cache")}
        command = [sys.executable, "-m", "service.cli", "serve", "--port", str(port), "--data-dir",
                   str(Path(tmp) / "data"), "--dev"]
        proc = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            t0 = time.perf_counter()
            while True:
                try:
                    if httpx.get(f"{base}/readyz", timeout=2).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if time.perf_counter() - t0 > 600:
                    raise SystemExit("the service did not become ready")
                time.sleep(0.2)
            print(f"service ready in {time.perf_counter() - t0:.1f} s")
            with httpx.Client(base_url=base, timeout=300) as c:
                first = _record(0, 1e-4)
                meta = {"rotation": "x_to_y", "bearing_clearances_um": {"4": 150, "5": 150}, "points": _points(first)}
                c.post("/v1/machines", json={"id": "k101", "rig": "paper", "metadata": meta}).raise_for_status()
                lat, ids = [], []
                for k in range(args.records):
                    body = _csv(_record(k, 1e-4 + 2e-6 * k))
                    t0 = time.perf_counter()
                    r = c.post("/v1/machines/k101/diagnoses", content=body, headers={"content-type": "text/csv"})
                    lat.append(time.perf_counter() - t0)
                    r.raise_for_status()
                    ids.append(r.json()["id"])
                print(f"{args.records} plain CSV exports ({len(body) / 1e6:.1f} MB each, gap volts) diagnosed: "
                      f"p50 {1e3 * statistics.median(lat):.0f} ms per record")
                url = f"/v1/diagnoses/{ids[-1]}/report"
                t0 = time.perf_counter()
                c.get(url).raise_for_status()
                first_s = time.perf_counter() - t0
                p50, size = _p50(c, url)
                print(f"report: first (rendered, {args.records} history points) {first_s:.2f} s; stored, 20 fetches: "
                      f"p50 {p50:.1f} ms ({size / 1e3:.0f} kB)")
                for plot in ("orbit", "centreline", "waveform"):
                    j, js = _p50(c, f"/v1/diagnoses/{ids[-1]}/plots/{plot}")
                    s, ss = _p50(c, f"/v1/diagnoses/{ids[-1]}/plots/{plot}", format="svg")
                    print(f"diagnosis plot {plot:10s}: JSON p50 {j:.1f} ms ({js / 1e3:.0f} kB), "
                          f"SVG p50 {s:.1f} ms ({ss / 1e3:.0f} kB)")
                for plot in ("trend", "bode", "polar"):
                    j, js = _p50(c, f"/v1/machines/k101/plots/{plot}")
                    s, ss = _p50(c, f"/v1/machines/k101/plots/{plot}", format="svg")
                    print(f"machine plot {plot:6s} ({args.records} diagnoses): JSON p50 {j:.1f} ms ({js / 1e3:.0f} kB),"
                          f" SVG p50 {s:.1f} ms ({ss / 1e3:.0f} kB)")
                row = c.get(f"/v1/diagnoses/{ids[-1]}").json()
                doc_row = {"id": row["id"], "machine_id": "k101", "created": row["created"], "doc": row["diagnosis"]}
            from service.storage import SqliteRepository  # the service's own rows, for the split below

            repo = SqliteRepository(Path(tmp) / "data" / "couplingdx.sqlite")
            history = repo.plot_history("k101", since=None, until=None, limit=500)
            _in_process(_record(0, 1e-4), doc_row, {"id": "k101", "name": "k101"}, history,
                        repo.plots(ids[-1]) or {})
        finally:
            proc.terminate()
            proc.wait(timeout=30)


if __name__ == "__main__":
    main()
