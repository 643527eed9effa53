"""Cross-check: couplingdx's diagnosis on records made by a peer rotordynamics package, ROSS.

Run: ``/tmp/rossvenv/bin/python bench/peer_ross.py`` (``--keep DIR`` keeps the NPZ records, ``--seed 7`` the
noise). ROSS (PyPI ``ross-rotordynamics``, tried with 2.3.0) is not a dependency of couplingdx: install it into
a separate virtual environment (``python -m venv --system-site-packages /tmp/rossvenv &&
/tmp/rossvenv/bin/pip install ross-rotordynamics "plotly<6"``; ROSS 2.3.0 fails to import with plotly 6 or
later). Without it the script says so and exits 2.

The train, built here in ROSS (SI units): a driver and a driven rotor, each 0.5 m of 50 mm steel shaft in
five Timoshenko elements with one disk (250 mm and 200 mm, 40 mm wide), on two linear bearings (kxx 10 MN/m,
kyy 15 MN/m, 2 kN s/m), joined by a flexible coupling (`ross.CouplingElement`, element 5 between nodes 5 and
6: 2 MN/m radial, 2 kN m/rad bending, 1 kg and 2e-3 kg m^2 a hub). Probes: x and y at the four bearings
(nodes 0, 4 | 7, 11), so nodes 4 and 7 are the bearings either side of the coupling.

Faults are ROSS's own: residual or large unbalance at the disks (`Rotor.run_misalignment` /
`run_time_response` with the unbalance force), and `ross.MisalignmentFlex` (Xia et al. 2019, a hexangular
flexible coupling) on the coupling element: ``parallel`` (an offset: the reaction force is mostly a steady
part and 2X), ``angular`` (its reaction force is odd orders, 1X and 3X), ``combined``. The time response is
integrated from rest; the first `SETTLE_S` are dropped so the records are steady. Each record gets white
probe noise (`NOISE_M` rms) and is written with `diagnostics.records.write_record` (NPZ), read back, and
diagnosed with no rig model (``diagnose(record, None, machine=...)``): the model-free tier must answer.

Scoring: healthy and unbalance count as one answer (a record with only unbalance is "not misaligned"); a
misaligned record is right when the answer is any misalignment class.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

SAMPLE_RATE_HZ = 4000.0
SIMULATED_S = 4.0
SETTLE_S = 1.5
"""Dropped from the start of each simulated response (s): the integration starts from rest, and the least
damped mode decays by well over 1e3 within it."""
NOISE_M = 0.5e-6
"""Probe noise, white, rms (m): a proximity probe's floor."""
PROBE_NODES = (0, 4, 7, 11)
COUPLING_NODES = (5, 6)
DISK_NODES = (2, 9)
RESIDUAL_UNBALANCE_KG_M = (5e-4, 3e-4)
"""Residual unbalance at the two disks (kg m; about G6.3 at 3000 rpm for some 15 kg a rotor), at 0 and 2 rad:
some 2-3 um of 1X at the bearings."""
COUPLING_RADIAL_N_M = 4e5
COUPLING_BENDING_N_M_RAD = 4e4
"""The flexible coupling's stiffness as ROSS's misalignment model sees it (its `radial_stiffness` and
`bending_stiffness`)."""
SPEEDS_HZ = (40.0, 50.0)
SPEED_RANGE_HZ = (35.0, 55.0)


@dataclass(frozen=True)
class Case:
    """One simulated record: ``truth`` in couplingdx's classes; ROSS's fault parameters in SI."""

    name: str
    truth: str
    speed_hz: float
    unbalance_kg_m: tuple[float, float] = RESIDUAL_UNBALANCE_KG_M
    mis_type: str | None = None
    offset_m: float = 0.0
    """Parallel offset, split equally between x and y (ROSS's ``mis_distance_x/_y``)."""
    angle_rad: float = 0.0


def cases() -> list[Case]:
    """The record set: per speed, healthy, unbalance, three offsets, two angles; one combined at the top speed."""
    out = []
    for f in SPEEDS_HZ:
        rpm = round(f * 60)
        out += [Case(f"healthy-{rpm}", "healthy", f),
                Case(f"unbalance-{rpm}", "unbalance", f, unbalance_kg_m=(5e-3, 3e-4)),
                *(Case(f"parallel-{round(d * 1e6)}um-{rpm}", "parallel_misalignment", f, mis_type="parallel",
                       offset_m=d) for d in (25e-6, 75e-6, 250e-6)),
                *(Case(f"angular-{a:g}deg-{rpm}", "angular_misalignment", f, mis_type="angular",
                       angle_rad=math.radians(a)) for a in (1.0, 5.0))]
    out.append(Case("combined-75um-5deg-3000", "combined_misalignment", 50.0, mis_type="combined",
                    offset_m=75e-6, angle_rad=math.radians(5.0)))
    return out


def build_train(rs: Any) -> Any:
    """The two-rotor train with its flexible coupling, as a `ross.Rotor` (see the module docstring)."""
    steel = rs.materials.steel

    def shaft(n: int) -> Any:
        return rs.ShaftElement(L=0.1, idl=0.0, odl=0.05, material=steel, n=n)

    coupling = rs.CouplingElement(m_l=1.0, m_r=1.0, Ip_l=2e-3, Ip_r=2e-3, kt_x=2e6, kt_y=2e6, kr_x=2e3, kr_y=2e3,
                                  kr_z=5e4, o_d=0.1, L=0.05, n=COUPLING_NODES[0])
    elements = [shaft(n) for n in range(5)] + [coupling] + [shaft(n) for n in range(6, 11)]
    disks = [rs.DiskElement.from_geometry(n=DISK_NODES[0], material=steel, width=0.04, i_d=0.05, o_d=0.25),
             rs.DiskElement.from_geometry(n=DISK_NODES[1], material=steel, width=0.04, i_d=0.05, o_d=0.20)]
    bearings = [rs.BearingElement(n=n, kxx=1e7, kyy=1.5e7, cxx=2e3, cyy=2e3) for n in PROBE_NODES]
    return rs.Rotor(elements, disks, bearings)


def simulate(rs: Any, rotor: Any, case: Case) -> np.ndarray:
    """ROSS's steady lateral response at the probe nodes: (n, 2 * len(PROBE_NODES)) in m, x then y a node."""
    t = np.arange(int(SIMULATED_S * SAMPLE_RATE_HZ)) / SAMPLE_RATE_HZ
    omega = 2 * math.pi * case.speed_hz
    nodes, phases = list(DISK_NODES), [0.0, 2.0]
    if case.mis_type is None:
        force = rotor.unbalance_force_over_time(nodes, list(case.unbalance_kg_m), phases, omega, t)
        result = rotor.run_time_response(speed=omega, F=force.T, t=t)
    else:
        half = case.offset_m / math.sqrt(2.0)
        result = rotor.run_misalignment(
            node=nodes, unbalance_magnitude=list(case.unbalance_kg_m), unbalance_phase=phases, speed=omega, t=t,
            coupling="flex", n=COUPLING_NODES[0], mis_type=case.mis_type, mis_distance_x=half, mis_distance_y=half,
            mis_angle=case.angle_rad, radial_stiffness=COUPLING_RADIAL_N_M,
            bending_stiffness=COUPLING_BENDING_N_M_RAD)
    keep = t >= SETTLE_S
    dofs = [6 * n + d for n in PROBE_NODES for d in (0, 1)]
    return np.asarray(result.yout)[keep][:, dofs]


def to_record(case: Case, response_m: np.ndarray, rng: np.random.Generator) -> Any:
    """A couplingdx record of the probe response, with white probe noise (m, SI)."""
    from diagnostics.records import Channel, Record

    channels = []
    for k, node in enumerate(PROBE_NODES):
        for d, (axis, angle) in enumerate((("x", 0.0), ("y", math.pi / 2))):
            samples = response_m[:, 2 * k + d] + rng.normal(0.0, NOISE_M, response_m.shape[0])
            channels.append(Channel(f"n{node}_{axis}", f"lateral_{axis}", samples, station=node,  # type: ignore[arg-type]
                                    probe_angle_rad=angle))
    return Record(machine_id="ross-train", sample_rate_hz=SAMPLE_RATE_HZ, channels=tuple(channels),
                  speed_hz=case.speed_hz, provenance=(f"ross {case.name}",))


def ratio(diagnosis: Any, station: int, k: int) -> float:
    """The larger kX/1X of the x and y probes at a station, from the diagnosis's own order spectra."""
    ratios = [float(s.amplitude[k] / s.amplitude[1]) for s in diagnosis.spectra
              if s.station == station and s.kind.startswith("lateral") and s.amplitude[1] > 0]
    return max(ratios) if ratios else math.nan


def right(truth: str, answer: str) -> bool:
    from diagnostics.library import MISALIGNED_CONDITIONS

    if truth in MISALIGNED_CONDITIONS:
        return answer in MISALIGNED_CONDITIONS
    return answer in ("healthy", "unbalance")


def gist(warnings: tuple[str, ...], common: set[str], width: int = 90) -> str:
    """The warnings of one record that not every record has, each cut to ``width`` characters; those that only
    repeat the tier's reason (printed beside them) are left out."""
    echo = ("model-free verdict (", "neither the rig model nor the rules")
    own = [w for w in warnings if w not in common and not w.startswith(echo)]
    return "; ".join(w[:width] for w in own) if own else "-"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keep", type=Path, help="keep the NPZ records in this directory")
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args(argv)
    try:
        import ross as rs
    except Exception as exc:  # not installed, or (ROSS 2.3.0 with plotly >= 6) failing on import
        reason = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        print(f"peer_ross: ROSS cannot be imported ({reason}); install ross-rotordynamics into a separate venv "
              "and run this script with that venv's python (see the module docstring)", file=sys.stderr)
        return 2
    from diagnostics.machine import MachineContext
    from diagnostics.pipeline import diagnose
    from diagnostics.records import read_record, write_record

    rotor = build_train(rs)
    machine = MachineContext(coupling_stations=COUPLING_NODES, speed_range_hz=SPEED_RANGE_HZ)
    rng = np.random.default_rng(args.seed)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for case in cases():
            path = folder / f"{case.name}.npz"
            write_record(to_record(case, simulate(rs, rotor, case), rng), path)
            d = diagnose(read_record(path), None, machine=machine)
            rows.append((case, d))
    common = set.intersection(*(set(d.warnings) for _, d in rows))
    print(f"ROSS {rs.__version__}; couplingdx model-free tier; probes at nodes {PROBE_NODES}, "
          f"coupling {COUPLING_NODES}; noise {NOISE_M * 1e6:g} um rms; seed {args.seed}")
    print("warnings on every record: " + ("; ".join(sorted(common)) or "-"))
    print(f"{'record':24} {'truth':21} {'answer':21} {'conf':>4} {'method':10} {'2X/1X n4':>8} {'n7':>5} "
          f"{'3X/1X n7':>8}  ok  reason | own warnings")
    for case, d in rows:
        ok = right(case.truth, d.condition)
        print(f"{case.name:24} {case.truth:21} {d.condition:21} {d.confidence:4.2f} {d.method:10} "
              f"{ratio(d, 4, 2):8.2f} {ratio(d, 7, 2):5.2f} {ratio(d, 7, 3):8.2f}  {'y' if ok else 'N'}   "
              f"{d.tier_reason.removeprefix('no rig model for this machine; ')} | {gist(d.warnings, common)}")
    misaligned = [right(c.truth, d.condition) for c, d in rows if c.mis_type is not None]
    sound = [right(c.truth, d.condition) for c, d in rows if c.mis_type is None]
    total = misaligned + sound
    print(f"\naccuracy {sum(total)}/{len(total)}; misaligned called misalignment {sum(misaligned)}/{len(misaligned)}; "
          f"healthy/unbalance not called misaligned {sum(sound)}/{len(sound)}; "
          f"exact class {sum(c.truth == d.condition for c, d in rows)}/{len(rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
