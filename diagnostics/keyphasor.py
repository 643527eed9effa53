"""The shaft angle from a keyphasor: robust edges (hysteresis, either polarity, slow and noisy edges), missed and
spurious pulses, drift, and the edges' jitter as the phase error of every order.

Thresholds with hysteresis at 0.5 -+ `keyphasor_hysteresis` of the pulse height; the polarity follows from the
duty cycle (a projection is a short high pulse, a notch a short low one) and the event is the leading edge of the
short state: a straight line through the edge's samples, where it crosses the midpoint. Revolutions are counted
from the pulse spacing, so a missed pulse is bridged (with a warning) and spurious ones are dropped.
"""

from __future__ import annotations

import math

import numpy as np

from diagnostics.config import DiagnosticsConfig
from diagnostics.errors import InsufficientDataError
from diagnostics.shaft import ShaftAngle

__all__ = ["from_keyphasor", "keyphasor_events"]


def keyphasor_events(x: np.ndarray, fs: float, *, hysteresis: float = 0.2) -> tuple[np.ndarray, str]:
    """Times (s) of the leading edges of the once-per-revolution mark, and the polarity found.

    The short state of the pulse train is the mark: a short high pulse is a projection (its rising edges),
    a short low one a notch (its falling edges). Each edge is the interpolated crossing of the midpoint,
    located between the hysteresis thresholds, so noise on a slow edge cannot make two events.
    """
    times, polarity = np.zeros(0), "flat"
    for tails in ((0.5, 99.5), (0.01, 99.99)):  # a mark under 0.5 % of a revolution hides inside the first
        times, polarity = _events(x, fs, hysteresis, *np.percentile(x, tails))
        if times.size >= 3:
            break
    return times, polarity


def _events(x: np.ndarray, fs: float, hysteresis: float, low: float, high: float) -> tuple[np.ndarray, str]:
    """`keyphasor_events` with the pulse's two levels given."""
    if not high > low:
        return np.zeros(0), "flat"
    mid = 0.5 * (low + high)
    polarity = "projection" if np.count_nonzero(x > mid) <= 0.5 * x.size else "notch"
    y = (x - mid) if polarity == "projection" else (mid - x)  # the mark is where y > 0
    band = hysteresis * (high - low)
    state = np.where(y > band, 1, np.where(y < -band, -1, 0))
    marked = np.flatnonzero(state)
    if marked.size < 2:
        return np.zeros(0), polarity
    filled = state[marked]
    rises = np.flatnonzero((filled[1:] == 1) & (filled[:-1] == -1))
    times = []
    for r in rises:  # the edge: from the last sample below the lower threshold to the first above the upper one
        a, b = int(marked[r]), int(marked[r + 1])
        idx = np.arange(a, b + 1)
        if idx.size >= 3:  # a slow edge: a straight line through its samples, crossing the midpoint
            slope, intercept = np.polyfit(idx, y[a : b + 1], 1)
            crossing = -intercept / slope if slope > 0 else 0.5 * (a + b)
        else:
            crossing = a + (-y[a]) / (y[b] - y[a])
        times.append(float(np.clip(crossing, a, b)) / fs)
    return np.asarray(times), polarity


def from_keyphasor(x: np.ndarray, fs: float, name: str, config: DiagnosticsConfig,
                    keyphasor_angle_rad: float) -> ShaftAngle:
    t_edges, polarity = keyphasor_events(x, fs, hysteresis=config.keyphasor_hysteresis)
    if polarity == "flat":
        raise InsufficientDataError(f"keyphasor channel {name!r} is constant: no once-per-revolution pulse")
    if len(t_edges) < 3:
        raise InsufficientDataError(
            f"keyphasor channel {name!r} has {len(t_edges)} pulses: at least 3 revolutions are needed")
    warnings = []
    gaps = np.diff(t_edges)
    period = float(np.median(gaps))
    keep = np.concatenate(([True], gaps > 0.5 * period))  # a spurious pulse inside a revolution
    if not keep.all():
        warnings.append(f"keyphasor channel {name!r}: {int(np.count_nonzero(~keep))} spurious pulses ignored")
        t_edges = t_edges[keep]
        gaps = np.diff(t_edges)
    counts = np.round(gaps / period)
    if np.any(counts < 1) or np.max(np.abs(gaps / period - counts)) > 0.25:
        raise InsufficientDataError(
            f"keyphasor channel {name!r} pulses are irregular (neither once per revolution nor missing ones): "
            "cannot follow the shaft")
    if np.any(counts > 1):
        warnings.append(f"keyphasor channel {name!r}: {int(np.sum(counts - 1))} missing pulses bridged")
    revs = np.concatenate(([0.0], np.cumsum(counts)))
    degree = 2 if len(t_edges) >= 5 else 1
    coef = np.polyfit(t_edges, revs, degree)
    residual = revs - np.polyval(coef, t_edges)
    if np.max(np.abs(residual)) > 0.25:
        raise InsufficientDataError(
            f"keyphasor channel {name!r} pulses are irregular (missing or extra pulses): cannot follow the shaft")
    if degree == 2:
        a2, f0, c = coef
        drift = 2.0 * a2
    else:
        f0, c = coef
        drift = 0.0
    dof = max(len(t_edges) - degree - 1, 1)
    jitter_rev = float(np.sqrt(np.sum(residual**2) / dof)) if len(t_edges) > degree + 1 else 0.0
    duration = (len(x) - 1) / fs
    span = max(float(t_edges[-1] - t_edges[0]), 1e-12)
    uncertainty = jitter_rev / span * math.sqrt(12.0 / len(t_edges)) + 1e-12
    uncovered = max(float(t_edges[0]), duration - float(t_edges[-1]))
    if uncovered * abs(float(f0)) > 2.0:  # more than two revolutions without a pulse at an end
        warnings.append(
            f"keyphasor channel {name!r} pulses cover only {t_edges[0]:.2f}-{t_edges[-1]:.2f} s of the "
            f"{duration:.2f} s record: the shaft angle outside is extrapolated from its speed and drift")
    extrapolated_rad = 2.0 * math.pi * _prediction_sigma(t_edges, degree, jitter_rev, (0.0, duration))
    if polarity == "notch":
        warnings.append(f"keyphasor channel {name!r} is a notch (negative-going): its falling edges mark the shaft")
    return ShaftAngle(speed_hz=float(f0), uncertainty_hz=uncertainty, source="keyphasor", phase_known=True,
                      drift_hz_s=float(drift), phase0_rad=float(2.0 * math.pi * c + keyphasor_angle_rad),
                      phase_error_rad=max(2.0 * math.pi * jitter_rev, extrapolated_rad, config.phase_error_rad),
                      warnings=tuple(warnings))


def _prediction_sigma(t_edges: np.ndarray, degree: int, jitter_rev: float, ends: tuple[float, float]) -> float:
    """Standard error (revolutions) of the fitted shaft angle at the record's ends: the jitter at the pulses,
    growing past the first and last of them (the polynomial extrapolated)."""
    design = np.vander(t_edges - t_edges.mean(), degree + 1)
    inverse = np.linalg.pinv(design.T @ design)
    at = np.vander(np.asarray(ends) - t_edges.mean(), degree + 1)
    return float(jitter_rev * np.sqrt(np.max(np.einsum("ij,jk,ik->i", at, inverse, at))))
