"""Benchmark: diagnostic accuracy on records the fit never saw, beside the in-model set, and the time per record.

Run: ``python bench/accuracy.py`` (``-n 300 --seed 7 --realism both --workers 2``; ``--keep DIR`` keeps the
generated sets and reuses them). It builds (or reuses) the paper rig's default library, generates the two
evaluation sets (`simulator.evalset`):

- ``model``: the library's own rig, solver and sensor model (self-consistency);
- ``field``: perturbed rigs (+-30 %), the rotating-frame reference path with the instantaneous line of centres,
  misalignment in any direction, either sense of rotation, field sensors (gains, gap errors, coloured noise,
  jittery keyphasors of either polarity, dead channels), a third without keyphasor or speed, and a family of
  flexible-coupling records with a dominant lateral 2X and no torsion;

diagnoses every record with the machine metadata an operator registers (speed range, keyphasor angle,
rotation, coupling stations) and prints, per set, per answering tier and per layout: accuracy on detectable
records (healthy and unbalance may be confused with each other; "detectable" by the diagnosis's own detection
limit, so beside it the accuracy on all records judged by the truth alone), healthy or unbalance called misaligned,
`unknown` among records inside the model's scope, flexible-coupling records called misalignment, the median
magnitude error and the coverage of the 95 % intervals, the misalignment direction error, the speed error of
records without keyphasor, and the median diagnosis time.

Targets (issue 11): field set >= 95 % right on detectable records, healthy/unbalance called misaligned <= 1 %,
unknown <= 5 % in scope, flexible records called misalignment >= 95 %, tacholess speed within 0.1 % on >= 99 %;
model set no worse than before (99 %, median magnitude error <= 1 %); <= 50 ms per 8-channel 2 s record.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from diagnostics.io import read  # noqa: E402
from diagnostics.library import CONDITIONS, MISALIGNED_CONDITIONS  # noqa: E402
from diagnostics.machine import MachineContext  # noqa: E402
from diagnostics.pipeline import diagnose  # noqa: E402
from simulator.defaults import default_library  # noqa: E402
from simulator.evalset import EvalSetSpec, generate_evaluation_set  # noqa: E402
from simulator.examples import reference_rig  # noqa: E402

BENIGN = ("healthy", "unbalance")
SHORT = {"healthy": "heal", "unbalance": "unb", "parallel_misalignment": "par", "angular_misalignment": "ang",
         "combined_misalignment": "comb", "unknown": "unk"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", "--n-records", type=int, default=300)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--realism", choices=("model", "field", "both"), default="both")
    parser.add_argument("--workers", type=int, default=2, help="processes generating the sets")
    parser.add_argument("--keep", type=Path, help="keep the sets here and reuse them (default: a temporary folder)")
    parser.add_argument("--json", type=Path, help="also write every result to this JSON file")
    args = parser.parse_args()

    rig = reference_rig()
    started = time.perf_counter()
    library, path = default_library(rig)
    print(f"library: {path} ({len(library)} points, {len(library.basis_speed_hz)} basis speeds), "
          f"ready in {time.perf_counter() - started:.1f} s")
    bases = library.bases()
    stations = tuple(s for c in rig.couplings for s in c.stations)
    realisms = ("model", "field") if args.realism == "both" else (args.realism,)
    dumped: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for realism in realisms:
            out = (args.keep or Path(tmp)) / f"{realism}-n{args.n_records}-s{args.seed}"
            truth_path = out / "truth.jsonl"
            if not truth_path.exists():
                started = time.perf_counter()
                generate_evaluation_set(rig, EvalSetSpec(n_records=args.n_records, seed=args.seed, realism=realism,
                                                         workers=args.workers), out)
                print(f"{realism} set: {args.n_records} records in {time.perf_counter() - started:.1f} s ({out})")
            truths = [json.loads(line) for line in truth_path.read_text().splitlines()]
            results = []
            for truth in truths:
                record = read(out / truth["file"])
                machine = _machine(truth, stations, record)
                t0, c0 = time.perf_counter(), time.process_time()
                try:
                    d = diagnose(record, bases, machine=machine)
                    error = None
                except Exception as exc:  # noqa: BLE001 - a refused record is a result too
                    d, error = None, f"{type(exc).__name__}: {exc}"
                elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
                results.append({"truth": truth, "diagnosis": d, "error": error, "seconds": elapsed, "cpu_s": cpu,
                                "channels": sum(c.kind != "keyphasor" for c in record.channels)})
            print(f"\n===== {realism} set (n = {len(results)}) =====")
            report(results)
            dumped += [{"realism": realism, "truth": r["truth"], "error": r["error"], "seconds": r["seconds"],
                        "cpu_s": r["cpu_s"],
                        "diagnosis": r["diagnosis"].to_dict() if r["diagnosis"] else None} for r in results]
    if args.json:
        args.json.write_text(json.dumps(dumped))


def _machine(truth: dict[str, Any], stations: tuple[int, ...], record: Any) -> MachineContext:
    meta = truth.get("machine")
    if not meta:  # the in-model set: its probes' zero is the model's, known to the synthetic gap error
        gaps = {c.name: 0.0 for c in record.channels if c.kind.startswith("lateral")}
        return MachineContext(coupling_stations=stations, reference_gaps_m=gaps,
                              reference_gap_uncertainty_m=max(truth.get("noise_gap_m", 0.5e-6), 1e-7))
    low, high = meta["speed_range_rpm"]
    gaps = {k: v * 1e-6 for k, v in meta.get("reference_gaps_um", {}).items()}
    return MachineContext(speed_range_hz=(low / 60.0, high / 60.0),
                          keyphasor_angle_rad=math.radians(meta["keyphasor_angle_deg"]), rotation=meta["rotation"],
                          coupling_stations=tuple(meta["coupling_stations"]), reference_gaps_m=gaps,
                          reference_gap_uncertainty_m=meta.get("reference_gap_uncertainty_um", 2.0) * 1e-6)


def _detectable(truth: dict, d) -> bool:
    ok = True
    if truth["offset_m"] > 0:
        ok &= truth["offset_m"] >= d.detection_offset_m
    if truth["angle_rad"] > 0:
        ok &= truth["angle_rad"] >= d.detection_angle_rad
    return bool(ok)


def _right(truth: dict, answer: str) -> bool:
    if truth.get("family") == "flexible":
        return answer in MISALIGNED_CONDITIONS
    if truth["condition"] in BENIGN:
        return answer in BENIGN
    return answer == truth["condition"]


def _percent(a: int, b: int) -> str:
    return f"{a}/{b} = {100 * a / b:.1f} %" if b else "n/a"


def report(results: list[dict]) -> None:
    refused = [r for r in results if r["diagnosis"] is None]
    done = [r for r in results if r["diagnosis"] is not None]
    if refused:
        print(f"refused: {len(refused)}: " + "; ".join(sorted({r['error'][:90] for r in refused})[:5]))
    gear = [r for r in done if r["truth"].get("family", "gear") == "gear"]
    flexible = [r for r in done if r["truth"].get("family") == "flexible"]
    labels = (*CONDITIONS, "unknown")
    matrix = Counter((r["truth"]["condition"], r["diagnosis"].condition) for r in gear)
    print(f"confusion matrix, gear-coupling records (rows: truth, columns: answer), n = {len(gear)}")
    print("      " + " ".join(f"{SHORT[c]:>5}" for c in labels))
    for t in CONDITIONS:
        print(f"{SHORT[t]:>5} " + " ".join(f"{matrix[(t, p)]:>5}" for p in labels))
    for layout in ("all", "full", "lateral"):
        subset = [r for r in gear if layout == "all" or r["truth"]["layout"] == layout]
        if not subset:
            continue
        print(f"\n-- layout {layout} (n = {len(subset)})")
        detectable = [r for r in subset if _detectable(r["truth"], r["diagnosis"])]
        for tier in ("any", "model", "model-free"):
            part = [r for r in detectable if tier == "any" or r["diagnosis"].method == tier]
            right = sum(_right(r["truth"], r["diagnosis"].condition) for r in part)
            print(f"   accuracy on detectable records, tier {tier:<10}: {_percent(right, len(part))}")
        right = sum(_right(r["truth"], r["diagnosis"].condition) for r in subset)
        print(f"   accuracy on all records (truth only, whatever the limit), tier any: {_percent(right, len(subset))}")
        misaligned = [r for r in subset if r["truth"]["condition"] in MISALIGNED_CONDITIONS]
        found = sum(r["diagnosis"].condition in MISALIGNED_CONDITIONS for r in misaligned)
        print(f"   misaligned records called some misalignment, all records: {_percent(found, len(misaligned))}")
        benign = [r for r in subset if r["truth"]["condition"] in BENIGN]
        wrong = sum(r["diagnosis"].condition in MISALIGNED_CONDITIONS for r in benign)
        print(f"   healthy or unbalance called misaligned: {_percent(wrong, len(benign))}")
        unknown = sum(r["diagnosis"].condition == "unknown" for r in subset)
        print(f"   unknown: {_percent(unknown, len(subset))}")
        tiers = Counter(r["diagnosis"].method for r in subset)
        print("   answered by: " + ", ".join(f"{k} {v}" for k, v in sorted(tiers.items())))
        _magnitudes(detectable)
    if flexible:
        called = sum(r["diagnosis"].condition in MISALIGNED_CONDITIONS for r in flexible)
        print(f"\nflexible-coupling (2X) records called misalignment: {_percent(called, len(flexible))}; answers: "
              + ", ".join(f"{k} {v}" for k, v in Counter(r["diagnosis"].condition for r in flexible).items()))
    _speed(done)
    for channels in sorted({r["channels"] for r in done}):
        part = [r for r in done if r["channels"] == channels]
        print(f"diagnosis time, {channels} channels: median {1e3 * statistics.median(r['seconds'] for r in part):.1f} "
              f"ms wall, {1e3 * statistics.median(r['cpu_s'] for r in part):.1f} ms CPU (n = {len(part)})")
    for source in ("keyphasor", "known", "spectrum"):
        part = [r for r in done if r["diagnosis"].speed.source == source]
        if part:
            print(f"diagnosis time, speed from the {source}: median "
                  f"{1e3 * statistics.median(r['cpu_s'] for r in part):.1f} ms CPU (n = {len(part)})")


def _magnitudes(detectable: list[dict]) -> None:
    for name, key in (("offset", "offset_m"), ("angle", "angle_rad")):
        errors, covered = [], 0
        for r in detectable:
            truth, d = r["truth"], r["diagnosis"]
            interval = getattr(d, key)
            if truth[key] > 0 and d.method == "model" and d.condition in MISALIGNED_CONDITIONS and interval.high > 0 \
                    and _has(d.condition, name):
                errors.append(abs(interval.estimate - truth[key]) / truth[key])
                covered += interval.low <= truth[key] <= interval.high
        if errors:
            print(f"   {name}: relative error median {100 * statistics.median(errors):.1f} %, 90th percentile "
                  f"{100 * float(np.percentile(errors, 90)):.1f} % (n = {len(errors)}); 95 % interval coverage "
                  f"{100 * covered / len(errors):.1f} %")
    errors, axis_only = [], 0
    for r in detectable:
        d, truth = r["diagnosis"], r["truth"]
        if d.direction_rad is not None and "direction_rad" in truth and d.condition == truth["condition"]:
            period = d.direction_modulo_rad  # 2 pi, or pi where only the axis is reported (no keyphasor)
            axis_only += period < 2 * math.pi
            errors.append(abs((d.direction_rad - truth["direction_rad"] + period / 2) % period - period / 2))
    if errors:
        print(f"   direction error: median {math.degrees(statistics.median(errors)):.1f} deg, 90th percentile "
              f"{math.degrees(float(np.percentile(errors, 90))):.1f} deg (n = {len(errors)}; {axis_only} known "
              "modulo 180 deg only, compared as axes)")


def _speed(done: list[dict]) -> None:
    tacholess = [r for r in done if r["diagnosis"].speed.source in ("spectrum", "known")]
    if not tacholess:
        return
    errors = [abs(r["diagnosis"].speed_hz - r["truth"]["speed_hz"]) / r["truth"]["speed_hz"] for r in tacholess]
    within = sum(e <= 1e-3 for e in errors)
    print(f"\nspeed without keyphasor within 0.1 %: {_percent(within, len(errors))}; median error "
          f"{100 * statistics.median(errors):.4f} %, worst {100 * max(errors):.3f} %")


def _has(condition: str, component: str) -> bool:
    prefix = "parallel" if component == "offset" else "angular"
    return condition == "combined_misalignment" or condition.startswith(prefix)


if __name__ == "__main__":
    main()
