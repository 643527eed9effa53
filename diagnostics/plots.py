"""The data of the plots a vibration engineer reads first: orbit, shaft centreline, waveform (per record), and
the per-diagnosis point of the machine-history plots (trend, Bode, polar). Pure functions, SI units, JSON-ready.

Frame: the machine's fixed frame, x vertical (up), y horizontal, angles from x towards y; a lateral probe at
angle a reads the shaft's displacement along (cos a, sin a). An XY pair is two lateral probes at one station
whose directions are not parallel; their readings are resolved into (x, y) by the 2x2 system of the two
directions, so the pair need not be at 0/90 degrees.

- **Orbit** (per pair): the unfiltered path over the first `ORBIT_REVOLUTIONS` revolutions (static part
  removed) and the 1X and 2X filtered ellipses over one revolution. Order k of each probe is the least-squares
  fit of ``a + sum_k (b_k cos k phi + c_k sin k phi)`` over the whole record, phi the diagnosis' shaft angle.
  Each ellipse is split into its forward (turning from x to y) and backward circles: semi-major ``F + B``,
  semi-minor ``|F - B|``, and it turns the way of the larger; the whirl is *forward* when that is the
  machine's rotation (`MachineContext.rotation`). The keyphasor mark is where the shaft's reference mark
  passes the keyphasor probe (only when the shaft angle comes from a keyphasor).
- **Centreline** (per pair): the static reading of each probe less its reference gap (slow roll or cold),
  resolved into (x, y): the shaft's position relative to its slow-roll position. With a diametral bearing
  clearance the clearance circle is drawn with the slow-roll position at its bottom (the shaft rests on the
  bearing at slow roll). Without reference gaps the position is the raw static reading (``referenced`` false).
- **Waveform**: every channel over the first `WAVEFORM_REVOLUTIONS` revolutions, with the keyphasor times.
- **History point** (`history_point`, from a diagnosis document): speed, 1X/2X amplitude and phase of each
  lateral and torsional channel, offset and angle with 95 % bounds, peak-to-peak vibration with the ISO
  boundaries: what the trend, Bode and polar plots of a machine need, kept with each diagnosis so that
  those plots need no re-analysis. Phases are the document's: order k reads ``Re(A exp(i k phi))``, so a
  response lagging the reference mark by theta has phase -theta.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from diagnostics.machine import MachineContext
from diagnostics.records import Record
from diagnostics.shaft import ShaftAngle

__all__ = ["ORBIT_REVOLUTIONS", "PLOTS_SCHEMA", "WAVEFORM_REVOLUTIONS", "history_point", "plot_data", "xy_pairs"]

PLOTS_SCHEMA = "couplingdx.plots/1"
ORBIT_REVOLUTIONS = 4
WAVEFORM_REVOLUTIONS = 4
POINTS_PER_REVOLUTION = 128
"""Points of a filtered ellipse, and at most per revolution of an unfiltered path or waveform."""
MAX_ORDER = 4
MIN_PAIR_ANGLE_RAD = math.radians(20.0)
"""Two probes closer in direction than this do not resolve a plane: no pair."""


def xy_pairs(record: Record) -> list[tuple[int | None, str, str]]:
    """(station, first probe, second probe) of every XY pair: per station, the first lateral probe and the next
    one whose direction differs by at least `MIN_PAIR_ANGLE_RAD` (mod pi)."""
    by_station: dict[int | None, list[Any]] = {}
    for c in record.channels:
        if c.kind.startswith("lateral") and c.probe_angle_rad is not None:
            by_station.setdefault(c.station, []).append(c)
    pairs = []
    for station, probes in by_station.items():
        used: set[str] = set()
        for i, a in enumerate(probes):
            if a.name in used:
                continue
            for b in probes[i + 1:]:
                if b.name in used:
                    continue
                gap = abs(math.sin(b.probe_angle_rad - a.probe_angle_rad))
                if gap >= math.sin(MIN_PAIR_ANGLE_RAD):
                    pairs.append((station, a.name, b.name))
                    used |= {a.name, b.name}
                    break
    return pairs


def _resolve(angle_a: float, angle_b: float) -> np.ndarray:
    """The 2x2 matrix taking the two probes' readings to (x, y)."""
    return np.linalg.inv(np.array([[math.cos(angle_a), math.sin(angle_a)], [math.cos(angle_b), math.sin(angle_b)]]))


def _order_fits(samples: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(static parts (m,), complex amplitudes A_k (m, MAX_ORDER)) of the channels ``samples`` (m, n), with
    x ~ a + sum_k Re(A_k exp(i k phi)): one least-squares solve for all channels (one design, many sides)."""
    columns = [np.ones_like(phi)]
    base = np.exp(1j * phi)
    power = np.ones_like(base)
    for _ in range(MAX_ORDER):
        power = power * base
        columns += [power.real, power.imag]
    design = np.stack(columns, axis=1)
    coef, *_ = np.linalg.lstsq(design, samples.T, rcond=None)
    return coef[0], (coef[1::2] - 1j * coef[2::2]).T


def _decimate(per_rev: float) -> int:
    return max(1, int(math.ceil(per_rev / POINTS_PER_REVOLUTION)))


def _keyphasor_times(angle: ShaftAngle, machine: MachineContext, duration_s: float) -> list[float]:
    """Times (s from the record's start) at which the reference mark passes the keyphasor probe."""
    if not angle.phase_known:
        return []
    mark = -machine.keyphasor_angle_rad if machine.mirrored else machine.keyphasor_angle_rad
    t = np.linspace(0.0, duration_s, max(2, int(duration_s * angle.mean_speed_hz(duration_s) * 64) + 2))
    turns = (angle(t) - mark) / (2 * math.pi)
    whole = np.floor(turns)
    hits = np.nonzero(np.diff(whole) > 0)[0]
    out = []
    for i in hits:  # linear interpolation of the crossing within the fine grid
        frac = (whole[i + 1] - turns[i]) / (turns[i + 1] - turns[i])
        out.append(float(t[i] + frac * (t[i + 1] - t[i])))
    return out


def _ellipse(ax: complex, ay: complex, k: int, rotation: str) -> dict[str, Any]:
    forward, backward = abs(ax + 1j * ay) / 2, abs(ax - 1j * ay) / 2
    theta = np.linspace(0.0, 2 * math.pi, POINTS_PER_REVOLUTION + 1)
    x = np.real(ax * np.exp(1j * theta))
    y = np.real(ay * np.exp(1j * theta))
    sense = "x_to_y" if forward >= backward else "y_to_x"
    mark = np.real(ax), np.real(ay)  # phi = 0 mod 2 pi: the reference mark at the x axis
    return {"order": k, "x_m": _list(x), "y_m": _list(y), "semi_major_m": forward + backward,
            "semi_minor_m": abs(forward - backward), "forward_m": forward, "backward_m": backward,
            "sense": sense, "whirl": "forward" if sense == rotation else "reverse",
            "phase0_m": {"x_m": float(mark[0]), "y_m": float(mark[1])}}


SIGNIFICANT_DIGITS = 6
"""Digits kept of every plotted series, relative to its largest value: far finer than a plot resolves, and
half the stored size of full precision (the plot data is kept with every diagnosis)."""


def _list(values: np.ndarray) -> list[float]:
    """``values`` as a list of floats rounded to `SIGNIFICANT_DIGITS` of the largest (JSON-ready, compact)."""
    arr = np.asarray(values, dtype=float)
    largest = float(np.max(np.abs(arr))) if arr.size else 0.0
    if not (largest > 0 and math.isfinite(largest)):
        return arr.tolist()
    return np.round(arr, SIGNIFICANT_DIGITS - 1 - math.floor(math.log10(largest))).tolist()


def _signed_area(x: np.ndarray, y: np.ndarray) -> float:
    return 0.5 * float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))


def plot_data(record: Record, angle: ShaftAngle, machine: MachineContext | None = None) -> dict[str, Any]:
    """Orbit, centreline and waveform data of ``record`` (the machine's frame), ``angle`` its diagnosis' shaft angle."""
    machine = machine or MachineContext()
    fs = record.sample_rate_hz
    t = np.arange(record.n_samples) / fs
    phi = angle(t)
    speed = angle.mean_speed_hz(record.duration_s)
    per_rev = fs / speed if speed > 0 else float(record.n_samples)
    kp_times = _keyphasor_times(angle, machine, record.duration_s)
    orbits, centreline = [], []
    pairs = xy_pairs(record)
    names = sorted({name for _, a, b in pairs for name in (a, b)})
    fits = dict(zip(names, zip(*_order_fits(np.stack([record.channel(n).samples for n in names]), phi),
                               strict=True), strict=True)) if names else {}
    for station, name_a, name_b in pairs:
        a, b = record.channel(name_a), record.channel(name_b)
        to_xy = _resolve(a.probe_angle_rad, b.probe_angle_rad)
        (static_a, amps_a), (static_b, amps_b) = fits[name_a], fits[name_b]
        static_a, static_b = float(static_a), float(static_b)
        n = min(record.n_samples, int(math.ceil(ORBIT_REVOLUTIONS * per_rev)) + 1)
        step = _decimate(per_rev)
        xy = to_xy @ np.stack([a.samples[:n:step] - static_a, b.samples[:n:step] - static_b])
        filtered = {}
        for k in (1, 2):
            ax, ay = to_xy @ np.array([amps_a[k - 1], amps_b[k - 1]])
            filtered[f"{k}X"] = _ellipse(complex(ax), complex(ay), k, machine.rotation)
        marks = []
        for tk in kp_times:
            if tk * fs <= n - 2:  # the path's position at the mark, between its two samples
                i = int(tk * fs)
                w = tk * fs - i
                ra, rb = ((1 - w) * c.samples[i] + w * c.samples[i + 1] for c in (a, b))
                pos = to_xy @ np.array([ra - static_a, rb - static_b])
                marks.append({"t_s": tk, "x_m": float(pos[0]), "y_m": float(pos[1])})
        area = _signed_area(xy[0], xy[1])
        orbits.append({"station": station, "probes": [name_a, name_b],
                       "probe_angles_deg": [math.degrees(a.probe_angle_rad), math.degrees(b.probe_angle_rad)],
                       "unfiltered": {"t_s": _list(t[:n:step]), "x_m": _list(xy[0]), "y_m": _list(xy[1]),
                                      "sense": "x_to_y" if area >= 0 else "y_to_x"},
                       "filtered": filtered, "keyphasor": marks, "whirl": filtered["1X"]["whirl"],
                       "rotation": machine.rotation})
        refs = [machine.reference_gaps_m.get(name_a), machine.reference_gaps_m.get(name_b)]
        referenced = all(r is not None for r in refs)
        shift = np.array([static_a - (refs[0] or 0.0), static_b - (refs[1] or 0.0)]) if referenced \
            else np.array([static_a, static_b])
        pos = to_xy @ shift
        clearance = machine.clearances_m.get(station) if station is not None else None
        centreline.append({"station": station, "probes": [name_a, name_b], "referenced": referenced,
                           "static_m": [static_a, static_b], "reference_m": refs,
                           "x_m": float(pos[0]), "y_m": float(pos[1]),
                           "clearance_m": clearance if referenced else None,
                           "clearance_centre_m": {"x_m": clearance / 2, "y_m": 0.0}
                           if (clearance and referenced) else None})
    n = min(record.n_samples, int(math.ceil(WAVEFORM_REVOLUTIONS * per_rev)) + 1)
    step = _decimate(per_rev)
    waveform = {"t_s": _list(t[:n:step]),
                "channels": [{"name": c.name, "kind": c.kind, "unit": c.unit, "station": c.station,
                              "samples": _list(c.samples[:n:step])} for c in record.channels],
                "keyphasor_t_s": [tk for tk in kp_times if tk <= n / fs]}
    return {"schema": PLOTS_SCHEMA, "speed_hz": speed, "phase_known": angle.phase_known,
            "rotation": machine.rotation, "orbit": orbits, "centreline": centreline, "waveform": waveform}


def history_point(doc: dict[str, Any]) -> dict[str, Any]:
    """What a diagnosis document adds to its machine's trend, Bode and polar plots (module docstring)."""
    orders: dict[str, Any] = {}
    for name, h in doc.get("harmonics", {}).items():
        entry: dict[str, Any] = {"kind": h["kind"], "station": h.get("station")}
        for k in (1, 2):
            if k in h["orders"]:
                i = h["orders"].index(k)
                entry[f"{k}X"] = {"amplitude": h["amplitude"][i], "phase_rad": h["phase_rad"][i]}
        orders[name] = entry
    sev = doc.get("severity") or {}
    speed = doc.get("speed_hz") or {}
    return {"speed_hz": speed.get("value"), "phase_known": speed.get("source") == "keyphasor",
            "condition": doc.get("condition"), "confidence": doc.get("confidence"),
            "offset_m": doc.get("offset_m"), "angle_rad": doc.get("angle_rad"),
            "pk_pk_m": sev.get("pk_pk_m"), "zone": sev.get("zone"), "boundaries_m": sev.get("boundaries_m"),
            "orders": orders}
