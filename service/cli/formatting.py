"""Readable reports: the harmonic table of `couplingdx simulate` and the diagnosis of `couplingdx diagnose`."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from diagnostics.pipeline import Diagnosis, Interval
    from diagnostics.signatures import Signature

__all__ = ["format_diagnosis", "format_table"]


def format_table(signature: Signature) -> str:
    """A readable harmonic table: amplitude of orders 0..8 per channel, in um or urad."""
    e = signature.excitation
    lines = [
        f"rig {signature.rig} ({signature.rig_hash}), coupling model {signature.coupling_model}",
        f"speed {signature.speed_hz:.4f} Hz ({signature.speed_hz * 60:.1f} rpm); offset {e.offset_m * 1e3:g} mm, "
        f"angle {e.angle_rad * 1e3:g} mrad at coupling {e.coupling}"
        + _unbalance_text(e.unbalance_stations, e.unbalance_kg_m),
        f"steady state: {'stable' if signature.solver.stable else 'UNSTABLE'} (Floquet spectral radius "
        f"{signature.solver.floquet_spectral_radius:.4f}), {signature.solver.method}, "
        f"{signature.solver.wall_s * 1e3:.1f} ms",
        "amplitudes: single-sided peak; lateral in um, torsion in urad; order 0 is the mean (signed);"
        " 0: below 1e-9 of the channel's largest",
        "",
    ]
    header = f"{'st':>3} {'body':<6} {'sig':<5} " + " ".join(f"{f'{k}X':>9}" for k in signature.orders)
    lines += [header, "-" * len(header)]
    for k, key in enumerate(signature.channels):
        values = signature.amplitude[k].copy()
        floor = 1e-9 * values.max()
        values[0] *= -1.0 if abs(signature.phase_rad[k][0]) > 1.0 else 1.0
        cells = " ".join(f"{v * 1e6:9.3g}" if abs(v) > floor else f"{'0':>9}" for v in values)
        lines.append(f"{key.station:>3} {key.body:<6} {key.signal:<5} {cells}")
    return "\n".join(lines) + "\n"


def _unbalance_text(stations: tuple[int, ...], kg_m: tuple[float, ...]) -> str:
    if not kg_m:
        return ""
    return "; unbalance " + ", ".join(f"{m:g} kg m @ st {s}" for s, m in zip(stations, kg_m, strict=True))


def format_diagnosis(d: Diagnosis) -> str:
    """A readable diagnosis report."""
    def interval(x: Interval, scale: float, unit: str) -> str:
        return f"{x.estimate * scale:.3g} {unit} (95 %: {x.low * scale:.3g} to {x.high * scale:.3g})"

    lines = [
        f"machine {d.machine_id or '-'}: {d.condition.replace('_', ' ').upper()} (confidence {d.confidence:.2f}, "
        f"{d.method} tier: {d.tier_reason})",
        *([f"SUSPECTED: {d.suspected.replace('_', ' ')} (probability {d.probabilities[d.suspected]:.2f}), "
           "below this record's detection limit"] if d.suspected else []),
        "probabilities: " + ", ".join(f"{k} {v:.3f}" for k, v in sorted(d.probabilities.items(), key=lambda i: -i[1])),
        f"speed {d.speed_hz * 60:.1f} rpm ({d.speed.source}, +- {d.speed.uncertainty_hz * 60:.2g} rpm)",
        f"offset {interval(d.offset_m, 1e3, 'mm')}; angle {interval(d.angle_rad, 1e3, 'mrad')}"
        + (f"; direction {math.degrees(d.direction_rad):.0f} deg from vertical" if d.direction_rad is not None else ""),
        _quality(d),
        f"detection limit of this record: offset {_limit(d.detection_offset_m, 1e3, 'mm')}, "
        f"angle {_limit(d.detection_angle_rad, 1e3, 'mrad')}",
        f"severity: zone {d.severity.zone} ({d.severity.channel}, {(d.severity.pk_pk_m or 0) * 1e6:.3g} um pk-pk; "
        f"A/B {d.severity.boundaries_m[0] * 1e6:.0f} um, B/C {d.severity.boundaries_m[1] * 1e6:.0f} um, "
        f"C/D {d.severity.boundaries_m[2] * 1e6:.0f} um)",
        "",
        "evidence:",
    ]
    for e in d.evidence:
        lines.append(f"  [{e.supports:>15}] {e.rule:<22} {e.channel or '':<18} {e.note}")
    if d.warnings:
        lines += ["", "warnings:"] + [f"  - {w}" for w in d.warnings]
    lines += ["", "harmonics (amplitude; lateral um, torsional urad; noise floor in brackets):"]
    for s in d.spectra:
        cells = " ".join(f"{a * 1e6:8.3g}" for a in s.amplitude)
        lines.append(f"  {s.channel:<14} {cells}   [{s.sigma[1] * 1e6:.2g}]")
    return "\n".join(lines) + "\n"


def _quality(d: Diagnosis) -> str:
    if d.fit is None:
        return "fit: no rig model was fitted"
    best = d.fit.fits[d.fit.best]
    return (f"fit: explains {100 * d.fit.explained_fraction:.0f} % of the signal above noise; p = {d.fit.p_value:.2g} "
            f"at the trusted model error; inferred model error {100 * best.model_error:.2g} %")


def _limit(value: float, scale: float, unit: str) -> str:
    return f"{value * scale:.3g} {unit}" if math.isfinite(value) else "not observable with this layout"
