"""Evidence an analyst recognises, and the ISO shaft-vibration zones.

Each `EvidenceItem` is one observation from the order spectra and what it suggests ('misalignment',
'no_misalignment', 'unbalance' or 'neutral'):

- ``lateral_2x_1x``: the lateral 2X against 1X at each probe; near a coupling, a significant 2X of at least
  half the 1X is the classic misalignment rule (ISO 13373-3 and common practice: parallel misalignment);
- ``centreline_shift``: the static reading against the probe's reference gap (only where one is given: an
  unreferenced gap says nothing); a significant shift near the coupling suggests misalignment. This is a
  signature of the paper's model (the angle loads the coupling's angular damper and shifts the
  centreline), not an established field rule: a real centreline also moves with load, oil film and heat;
- ``centreline_across_coupling``: where referenced probes stand either side of the coupling, the shift is
  judged by the pair: an angle moves the journals either side in opposite directions, a reference gap in
  error moves one probe, a load or thermal change moves both alike. Where such a pair exists it is the
  indicator, and the single probes' shifts are reported only;
- ``torsional_odd_orders``: odd torsional orders (1, 3, 5X) significant and at least twice the even ones.
  This too is the paper's model's signature (the square-wave gear-mesh torque of a parallel offset), not
  common practice; few machines have torsional sensors to check it against;
- ``phase_across_coupling``: the phase difference of the radial 1X or 2X (whichever is stronger) between
  probes either side of the coupling. Common practice: radial phase about 180 deg across the coupling is
  parallel (offset) misalignment, axial phase 180 deg is angular; records here have no axial probes, so
  this rule speaks for an offset only (and only beside a misalignment indicator);
- ``dominant_1x``: the share of the dynamic line energy carried by 1X (a steady, dominant 1X is unbalance).

A line counts when its amplitude exceeds `rule_significance` times its noise (RMS) and the model-error floor
of its kind (`line_noise`): a line the model would never take as evidence is none for the rules either.
Zones A/B/C/D grade each probe's peak-to-peak displacement against the boundaries K / sqrt(rpm) um of
ISO 7919-3 (coupled industrial machines; ISO 20816-2 gives the same form).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from diagnostics.config import DEFAULT_CONFIG, DiagnosticsConfig
from diagnostics.machine import MachineContext
from diagnostics.orders import OrderSpectrum

__all__ = ["TORSIONAL_EVEN", "TORSIONAL_ODD", "EvidenceItem", "Severity", "TorsionalOrders", "collect_evidence",
           "iso_zone", "line_noise", "near_coupling", "significant", "torsional_orders"]

TORSIONAL_ODD = (1, 3, 5)
"""The odd torsional orders of the gear-mesh square-wave torque (the paper's model of an offset)."""
TORSIONAL_EVEN = (2, 4, 6)


@dataclass(frozen=True)
class EvidenceItem:
    """One observation and what it suggests."""

    rule: str
    channel: str | None
    observed: float | None
    """None where the quantity is undefined (a 2X/1X ratio without any 1X)."""
    threshold: float | None
    unit: str
    supports: str
    note: str

    def to_dict(self) -> dict[str, object]:
        return {"rule": self.rule, "channel": self.channel, "observed": self.observed, "threshold": self.threshold,
                "unit": self.unit, "supports": self.supports, "note": self.note}


@dataclass(frozen=True)
class Severity:
    """ISO zone per lateral probe and the worst one."""

    zone: str | None
    channel: str | None
    pk_pk_m: float | None
    zones: dict[str, str]
    boundaries_m: tuple[float, float, float]


def iso_zone(pk_pk_m: float, speed_rpm: float, config: DiagnosticsConfig = DEFAULT_CONFIG) -> str:
    """Zone A, B, C or D of a peak-to-peak shaft displacement at ``speed_rpm``."""
    limits = [k / math.sqrt(speed_rpm) * 1e-6 for k in config.iso_boundaries_um_sqrt_rpm]
    for zone, limit in zip("ABC", limits, strict=True):
        if pk_pk_m <= limit:
            return zone
    return "D"


def line_noise(spectrum: OrderSpectrum, k: int, config: DiagnosticsConfig = DEFAULT_CONFIG) -> float:
    """The smallest amplitude order ``k`` could show without meaning anything: its noise (RMS of the complex
    amplitude) and the floor below which the model, and so the rules, trust no line."""
    floor = config.floor_torsional_rad if spectrum.kind == "torsional" else config.floor_lateral_m
    return math.hypot(math.sqrt(2.0) * float(spectrum.sigma[k]), floor)


def significant(spectrum: OrderSpectrum, k: int, config: DiagnosticsConfig = DEFAULT_CONFIG,
                value: complex | None = None) -> bool:
    """Whether order ``k`` (or ``value`` in its place, e.g. a fit residual) stands out: `rule_significance`
    times its `line_noise`."""
    amplitude = abs(spectrum.coefficients[k] if value is None else value)
    return bool(amplitude > config.rule_significance * line_noise(spectrum, k, config))


@dataclass(frozen=True)
class TorsionalOrders:
    """Sizes (rad) of a torsional spectrum's odd and even orders (`TORSIONAL_ODD`, `TORSIONAL_EVEN`) and the
    noise of the odd ones together."""

    odd: float
    even: float
    noise: float

    def dominant(self, config: DiagnosticsConfig = DEFAULT_CONFIG) -> bool:
        """Significant odd orders at least `rule_torsional_odd_even` times the even ones."""
        return bool(self.odd > config.rule_significance * self.noise
                    and self.odd >= config.rule_torsional_odd_even * self.even)


def torsional_orders(spectrum: OrderSpectrum, config: DiagnosticsConfig = DEFAULT_CONFIG,
                     odd_values: np.ndarray | None = None) -> TorsionalOrders:
    """Odd and even order sizes of ``spectrum`` (root sum square); ``odd_values`` in place of the odd
    coefficients (e.g. what a fit leaves unexplained of them)."""
    odd = spectrum.coefficients[list(TORSIONAL_ODD)] if odd_values is None else np.asarray(odd_values)
    return TorsionalOrders(odd=float(np.linalg.norm(odd)),
                           even=float(np.linalg.norm(spectrum.amplitude[list(TORSIONAL_EVEN)])),
                           noise=math.sqrt(sum(line_noise(spectrum, k, config) ** 2 for k in TORSIONAL_ODD)))


def near_coupling(spectra: Sequence[OrderSpectrum], coupling_stations: Sequence[int]) -> set[int]:
    """Stations at a coupling or next to one among those measured (all of them when no coupling is known)."""
    measured = sorted({s.station for s in spectra if s.station is not None})
    if not coupling_stations:
        return set(measured)
    near = set(coupling_stations)
    for c in coupling_stations:
        below = [s for s in measured if s < c and s not in coupling_stations]
        above = [s for s in measured if s > c and s not in coupling_stations]
        near |= set(below[-1:]) | set(above[:1])
    return near


def collect_evidence(spectra: Sequence[OrderSpectrum], speed_hz: float, machine: MachineContext,
                     config: DiagnosticsConfig = DEFAULT_CONFIG) -> tuple[list[EvidenceItem], Severity]:
    """Return the evidence items and the severity of a record's order spectra."""
    items: list[EvidenceItem] = []
    near = near_coupling(spectra, machine.coupling_stations)
    lateral = [s for s in spectra if s.kind.startswith("lateral")]
    across = _centreline_across_coupling(lateral, machine, near, config)
    paired = {kind for _, kind in across}
    items += [e for e, _ in across]
    for s in lateral:
        a1, a2 = float(s.amplitude[1]), float(s.amplitude[2])
        ratio = a2 / a1 if a1 > 0 else None  # undefined without a 1X
        is_near = s.station in near
        hit = is_near and significant(s, 2, config) and (ratio is None or ratio >= config.rule_2x_1x)
        where = "near the coupling" if is_near else "away from the coupling"
        items.append(EvidenceItem(
            "lateral_2x_1x", s.channel, ratio, config.rule_2x_1x, "ratio", "misalignment" if hit else "neutral",
            f"2X {a2 * 1e6:.3g} um (noise {s.sigma[2] * 1e6:.2g} um), 1X {a1 * 1e6:.3g} um, {where}"))
        reference = machine.reference_gaps_m.get(s.channel)
        if reference is not None:
            shift, sigma = _static_shift(s, reference, machine)
            threshold = config.rule_significance * sigma
            shifted = is_near and abs(shift) > threshold
            supports = "no_misalignment"
            if shifted:  # a pair across the coupling tells an angle from a gap error: then it speaks, not this
                supports = "neutral" if s.kind in paired else "misalignment"
            items.append(EvidenceItem(
                "centreline_shift", s.channel, shift, threshold, "m", supports,
                f"static shift {shift * 1e6:.3g} um against the reference gap, {where}"
                + (" (judged with the probe across the coupling)" if s.kind in paired else "")))
        dynamic = s.amplitude[1:] ** 2
        lines = np.array([significant(s, k, config) for k in range(1, len(s.orders))])
        energy = float(np.sum(dynamic[lines]))
        if lines[0] and energy > 0:
            share = float(dynamic[0] / energy)
            items.append(EvidenceItem(
                "dominant_1x", s.channel, share, config.rule_1x_dominance, "fraction",
                "unbalance" if share >= config.rule_1x_dominance else "neutral",
                f"1X carries {100 * share:.0f} % of the significant line energy"))
    for s in (s for s in spectra if s.kind == "torsional"):
        t = torsional_orders(s, config)
        items.append(EvidenceItem(
            "torsional_odd_orders", s.channel, t.odd, config.rule_significance * t.noise, "rad",
            "misalignment" if t.dominant(config) else "no_misalignment",
            f"odd orders {t.odd * 1e6:.3g} urad, even {t.even * 1e6:.3g} urad (gear-mesh square-wave torque)"))
    items += _phase_across_coupling(spectra, machine.coupling_stations, config)
    zones = {s.channel: iso_zone(s.pk_pk, speed_hz * 60.0, config) for s in lateral}
    worst = max(lateral, key=lambda s: s.pk_pk, default=None)
    limits = tuple(k / math.sqrt(speed_hz * 60.0) * 1e-6 for k in config.iso_boundaries_um_sqrt_rpm)
    severity = Severity(zone=zones[worst.channel] if worst else None, channel=worst.channel if worst else None,
                        pk_pk_m=worst.pk_pk if worst else None, zones=zones,
                        boundaries_m=limits)  # type: ignore[arg-type]
    return items, severity


def _static_shift(s: OrderSpectrum, reference: float, machine: MachineContext) -> tuple[float, float]:
    """The static reading less the probe's reference gap (m), and its standard error."""
    return float(s.coefficients[0].real) - reference, math.hypot(float(s.sigma[0]), machine.reference_gap_uncertainty_m)


def _centreline_across_coupling(lateral: Sequence[OrderSpectrum], machine: MachineContext, near: set[int],
                                config: DiagnosticsConfig) -> list[tuple[EvidenceItem, str]]:
    """The centreline shift of the nearest referenced probes either side of the coupling, per direction, split
    into the part opposite across the coupling and the common part. An angle loads the coupling with equal and
    opposite moments, so the journals either side move opposite ways (the paper's model; measured on its field
    records: +80 / -97 um for 8 mrad); a reference gap in error, or a common move (load, thermal growth), is
    one-sided or common. The indicator fires when the opposite part is significant and larger than the common
    one. Returns (item, probe kind) pairs."""
    if len(machine.coupling_stations) < 2:
        return []
    left, right = min(machine.coupling_stations), max(machine.coupling_stations)
    found = []
    for kind in ("lateral_x", "lateral_y"):
        referenced = [s for s in lateral if s.kind == kind and s.station in near
                      and s.channel in machine.reference_gaps_m]
        a = [s for s in referenced if s.station <= left]  # type: ignore[operator]
        b = [s for s in referenced if s.station >= right]  # type: ignore[operator]
        if not a or not b:
            continue
        sa = max(a, key=lambda s: s.station)  # type: ignore[arg-type, return-value]
        sb = min(b, key=lambda s: s.station)  # type: ignore[arg-type, return-value]
        (shift_a, sigma_a), (shift_b, sigma_b) = (_static_shift(s, machine.reference_gaps_m[s.channel], machine)
                                                  for s in (sa, sb))
        opposite, common = 0.5 * (shift_a - shift_b), 0.5 * (shift_a + shift_b)
        threshold = config.rule_significance * 0.5 * math.hypot(sigma_a, sigma_b)
        fired = abs(opposite) > threshold and abs(opposite) > abs(common)
        found.append((EvidenceItem(
            "centreline_across_coupling", f"{sa.channel}/{sb.channel}", opposite, threshold, "m",
            "misalignment" if fired else "no_misalignment",
            f"static shifts {shift_a * 1e6:.3g} and {shift_b * 1e6:.3g} um either side of the coupling: "
            f"{opposite * 1e6:.3g} um opposite, {common * 1e6:.3g} um common"), kind))
    return found


def _phase_across_coupling(spectra: Sequence[OrderSpectrum], coupling_stations: Sequence[int],
                           config: DiagnosticsConfig) -> list[EvidenceItem]:
    """Phase difference between sensors either side of the coupling: of the stronger of the radial 1X and 2X
    (both sides significant) for lateral probes, of the dominant significant order for torsional sensors
    (reported, never an indicator)."""
    if len(coupling_stations) < 2:
        return []
    left, right = min(coupling_stations), max(coupling_stations)
    items = []
    for kind in ("lateral_x", "lateral_y", "torsional"):
        same = [s for s in spectra if s.kind == kind and s.station is not None]
        a = [s for s in same if s.station <= left]
        b = [s for s in same if s.station >= right]
        if not a or not b:
            continue
        sa = max(a, key=lambda s: s.station)
        sb = min(b, key=lambda s: s.station)
        candidates = range(1, len(sa.orders)) if kind == "torsional" else (1, 2)
        orders = [k for k in candidates if significant(sa, k, config) and significant(sb, k, config)]
        if not orders:
            continue
        k = max(orders, key=lambda k: sa.amplitude[k] + sb.amplitude[k])
        diff = float((np.angle(sb.coefficients[k]) - np.angle(sa.coefficients[k]) + math.pi) % (2 * math.pi) - math.pi)
        opposed = kind != "torsional" and abs(abs(math.degrees(diff)) - 180.0) <= config.rule_phase_window_deg
        items.append(EvidenceItem(
            "phase_across_coupling", f"{sa.channel}/{sb.channel}", math.degrees(diff), None, "deg",
            "neutral", f"{k}X phase of {sb.channel} minus {sa.channel}"
            + (": opposed across the coupling (radial: parallel misalignment, with a misalignment indicator)"
               if opposed else "")))
    return items
