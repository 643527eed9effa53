"""Records the diagnostics did not make: perturbed rigs, another solver path, field sensors, other coupling physics.

A diagnosis checked only on records of its own model and solver proves self-consistency, not accuracy.
`field_record` makes a record as a real machine would give it:

- the rig is not the library's: every bearing coefficient, the coupling's inertias, stiffnesses and
  dampers are scaled by independent factors within +-`rig_spread`, the torsional drive support within
  a factor `drive_spread`;
- the response comes from the rotating-frame reference path (`simulator.integrate`: trapezoidal
  marching with the *instantaneous* line of centres, unbalance and misalignment together, shooting on
  the one-revolution map), not from the fast solver the library was built with;
- the misalignment is in any radial direction; the shaft may turn either way (the record then says so
  in its machine metadata, and the probes see the mirror image);
- the family ``flexible`` replaces the gear coupling's physics by a flexible coupling's: aligned gear
  mesh, plus a force along the misalignment at twice the speed on the two hubs (equal and opposite), as
  flexible-coupling misalignment models give (a dominant lateral 2X at the coupling, no torsion);
- the sensors are a field installation's: gains off by up to +-`gain_spread`, probe directions off by a
  few degrees, static gaps off by tens of micrometres, coloured noise (broadband, 1/f, mains at 50 or 60 Hz
  with harmonics), a keyphasor with jitter, a finite rise time and either polarity (notch or projection),
  a slow speed drift, and now and then a dead channel left out;
- the machine's registration is not the truth either: the keyphasor angle is off by a few degrees, the
  operating range is wider than the speeds the machine runs at, machines differ in how far their gaps are
  off (the diagnosis assumes one figure), and a slow-roll reference is stated to 2 µm whatever it holds to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from diagnostics.records import Channel, Record
from diagnostics.signatures import sensor_body
from simulator.assembly import TH, RigModel, X, Y, build_model, dof
from simulator.config import Misalignment, OperatingPoint, RigConfig, Unbalance
from simulator.coupling import constraint_matrix
from simulator.errors import ModelError
from simulator.periodic import solve_periodic
from simulator.results import channel_keys
from simulator.sensors import SensorLayout

__all__ = ["FAMILIES", "FieldNoise", "FieldRealism", "FieldTruth", "field_record", "perturbed_rig"]

FAMILIES = ("gear", "flexible")
MAX_DRAWS = 50


@dataclass(frozen=True)
class FieldNoise:
    """Noise of one installation (RMS, SI): broadband white, 1/f (pink) and mains lines per sensor type."""

    lateral_m: float
    torsional_rad: float
    pink_fraction: float = 1.0
    """RMS of the 1/f part relative to the white part."""
    mains_fraction: float = 1.0
    """Amplitude of each mains line (fundamental and the next two harmonics) relative to the white RMS."""


LAB = FieldNoise(lateral_m=1e-9, torsional_rad=10e-9)
FIELD = FieldNoise(lateral_m=0.2e-6, torsional_rad=0.5e-6)


@dataclass(frozen=True)
class FieldRealism:
    """How far a field record departs from the library's model (see the module docstring)."""

    rig_spread: float = 0.3
    drive_spread: float = 2.0
    steps_per_rev: int = 512
    """Steps per revolution of the reference path (N = 512 against 1024 agrees to about 1 %: the difference is
    one more model error the diagnosis must tolerate)."""
    gain_spread: float = 0.1
    probe_angle_error_rad: float = math.radians(3.0)
    gap_error_m: tuple[float, float] = (10e-6, 60e-6)
    """Range of a machine's RMS static-gap error (log-uniform per machine): the diagnosis assumes one figure
    (30 µm by default), the machines it meets are better or worse than that."""
    reference_gap_error_m: tuple[float, float] = (1e-6, 5e-6)
    """Range of a machine's RMS slow-roll reference error (thermal growth between the reference and the record,
    log-uniform per machine); its registration states `registered_reference_gap_error_m` whatever it is."""
    registered_reference_gap_error_m: float = 2e-6
    keyphasor_angle_error_rad: float = math.radians(3.0)
    """RMS error of the keyphasor angle as registered (a mark placed or measured by hand)."""
    speed_range_margin: float = 0.1
    """The registered operating range is the drawn speed range widened by up to this fraction at each end."""
    noises: tuple[FieldNoise, ...] = (LAB, FIELD)
    keyphasor_jitter_rad: float = 5e-3
    """Largest RMS jitter of the keyphasor edges as shaft angle."""
    dead_channel_probability: float = 0.1
    max_drift_fraction: float = 0.005
    reverse_rotation_probability: float = 0.5
    flexible_2x_1x: tuple[float, float] = (0.6, 4.0)
    """Range of the 2X/1X ratio the flexible-coupling force gives at the coupling's probes."""
    flexible_2x_m: tuple[float, float] = (2e-6, 20e-6)
    """Range of the 2X amplitude at the coupling's probes (log-uniform): a misalignment a plant would notice."""


@dataclass(frozen=True)
class FieldTruth:
    """What produced a field record, and the machine metadata an operator would register."""

    condition: str
    family: str
    offset_m: float
    angle_rad: float
    direction_rad: float
    """Direction of the misalignment in the machine's own frame (from vertical towards horizontal)."""
    unbalance_kg_m: float
    speed_hz: float
    noise: FieldNoise
    stable: bool
    machine: dict[str, Any]
    """``keyphasor_angle_deg``, ``rotation``, ``speed_range_rpm``, ``coupling_stations``, and for some
    machines ``reference_gaps_um`` (slow-roll readings per probe) with ``reference_gap_uncertainty_um``."""
    rig_factors: dict[str, float] = field(default_factory=dict)
    dead_channels: tuple[str, ...] = ()
    flexible_2x_1x: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"condition": self.condition, "family": self.family, "offset_m": self.offset_m,
                "angle_rad": self.angle_rad, "direction_rad": self.direction_rad,
                "unbalance_kg_m": self.unbalance_kg_m, "speed_hz": self.speed_hz,
                "noise_lateral_m": self.noise.lateral_m, "noise_torsional_rad": self.noise.torsional_rad,
                "stable": self.stable, "machine": self.machine, "rig_factors": self.rig_factors,
                "dead_channels": list(self.dead_channels), "flexible_2x_1x": self.flexible_2x_1x}


def perturbed_rig(rig: RigConfig, rng: np.random.Generator, *, spread: float = 0.3,
                  drive_spread: float = 2.0) -> tuple[RigConfig, dict[str, float]]:
    """The rig with every bearing coefficient and coupling constant scaled within +-``spread`` (independently),
    and the drive support within a factor ``drive_spread``; also returns the factors drawn."""
    factors: dict[str, float] = {}

    def draw(name: str, width: float = spread) -> float:
        factors[name] = float(rng.uniform(1.0 - width, 1.0 + width))
        return factors[name]

    data = rig.model_dump()
    for b, bearing in enumerate(data["bearings"]):
        for key in ("stiffness_n_m", "damping_n_s_m"):
            bearing[key] = [[v * draw(f"bearings.{b}.{key}.{i}{j}") for j, v in enumerate(row)]
                            for i, row in enumerate(bearing[key])]
    for c, coupling in enumerate(data["couplings"]):
        for key in ("k_lateral_n_m", "k_torsional_nm_rad", "c_lateral_n_s_m", "c_angular_nm_s_rad"):
            coupling[key] *= draw(f"couplings.{c}.{key}")
        for part in ("hub", "sleeve_half"):
            for key in ("mass_kg", "polar_inertia_kg_m2", "diametral_inertia_kg_m2"):
                coupling[part][key] *= draw(f"couplings.{c}.{part}.{key}")
    for key in ("stiffness_nm_rad", "damping_nm_s_rad"):
        factors[f"drive.{key}"] = float(drive_spread ** rng.uniform(-1.0, 1.0))
        data["drive"][key] *= factors[f"drive.{key}"]
    data["name"] = f"{rig.name}-perturbed"
    return RigConfig.from_mapping(data, source="perturbed rig"), factors


def _aligned_receptance_2x(model: RigModel, speed_hz: float, force: np.ndarray) -> np.ndarray:
    """Reduced-coordinate complex amplitude of the response to Re(force e^{2i Omega t}) with the coupling
    aligned (then the fixed-frame model is linear and time-invariant: one complex solve)."""
    omega = 2.0 * math.pi * speed_hz
    t = constraint_matrix(model, np.zeros((len(model.meshes), 2)))
    m = t.T @ model.mass @ t
    c = t.T @ (model.damping + omega * model.gyroscopic + model.bearing_damping) @ t
    k = t.T @ (model.stiffness + model.bearing_stiffness + omega * model.circulatory) @ t
    w = 2.0 * omega
    return np.linalg.solve(k - w**2 * m + 1j * w * c, t.T @ force)


def _harmonics(samples: np.ndarray, max_order: int) -> np.ndarray:
    """Single-sided complex harmonics 0..max_order of rows sampled uniformly over one revolution."""
    c = np.fft.rfft(samples, axis=1)[:, : max_order + 1] / samples.shape[1]
    c[:, 1:] *= 2.0
    return c


def _synth(harmonics: np.ndarray, shaft_angle: np.ndarray) -> np.ndarray:
    """Rows of sum_k Re(c_k e^{ik phi}) at the shaft angles ``phi``."""
    out = np.repeat(harmonics[:, :1].real, shaft_angle.size, axis=1)
    base = np.exp(1j * shaft_angle)
    power = base.copy()
    for k in range(1, harmonics.shape[1]):
        out += (harmonics[:, k : k + 1] * power[None, :]).real
        power *= base
    return out


def _coloured(rng: np.random.Generator, n: int, fs: float, rms: float, noise: FieldNoise, mains_hz: float
              ) -> np.ndarray:
    """White + 1/f + mains lines (50 or 60 Hz and two harmonics), each scaled from ``rms``."""
    white = rms * rng.standard_normal(n)
    spectrum = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, 1.0 / fs)
    spectrum[1:] /= np.sqrt(f[1:] / f[1])
    spectrum[0] = 0.0
    pink = np.fft.irfft(spectrum, n)
    pink *= noise.pink_fraction * rms / max(float(np.std(pink)), 1e-300)
    t = np.arange(n) / fs
    mains = sum(noise.mains_fraction * rms * rng.uniform(0.3, 1.0)
                * np.cos(2 * math.pi * h * mains_hz * t + rng.uniform(0, 2 * math.pi)) for h in (1, 2, 3))
    return white + pink + mains


def _keyphasor(shaft_angle: np.ndarray, fs: float, speed_hz: float, rng: np.random.Generator, jitter_rad: float,
               notch: bool) -> np.ndarray:
    """Once-per-revolution pulse of 3 % of a turn at the mark (shaft angle 0), with timing jitter per
    revolution, a rise time of a few samples, a random height and noise; a notch is the inverted train."""
    revolution = np.floor(shaft_angle / (2 * math.pi))
    jitter = rng.normal(0.0, jitter_rad, size=int(revolution.max() - revolution.min()) + 2)
    local = shaft_angle - 2 * math.pi * revolution - jitter[(revolution - revolution.min()).astype(int)]
    wrapped = (local + math.pi) % (2 * math.pi) - math.pi
    width = 2 * math.pi * 0.03
    rise = rng.uniform(1.0, 6.0) * 2 * math.pi * speed_hz / fs  # rise time of 1 to 6 samples, in shaft angle
    inside = np.minimum(wrapped, width - wrapped)
    pulse = np.clip(0.5 + inside / rise, 0.0, 1.0)
    if notch:
        pulse = 1.0 - pulse
    height = rng.uniform(2.0, 10.0)
    return height * pulse + 0.02 * height * rng.standard_normal(pulse.size) - rng.uniform(0.0, 5.0)


def _coupling_probe_rows(model: RigModel) -> list[int]:
    """Reduced x, y rows of the journals next to every coupling (where the 2X/1X ratio is judged)."""
    stations = [b.station for b in model.rig.bearings]
    couplings = [s for c in model.rig.couplings for s in c.stations]
    near = {max((s for s in stations if s < min(couplings)), default=None),
            min((s for s in stations if s > max(couplings)), default=None)} - {None}
    r = model.full_to_reduced
    return [r[dof(model.body_index(s), loc)] for s in sorted(near) for loc in (X, Y)]  # type: ignore[arg-type]


def field_record(rig: RigConfig, layout: SensorLayout, *, rng: np.random.Generator, condition: str, family: str,
                 offset_m: float, angle_rad: float, unbalance_kg_m: float, speed_hz: float,
                 speed_range_hz: tuple[float, float], sample_rate_hz: float = 8000.0, duration_s: float = 2.0,
                 realism: FieldRealism = FieldRealism(), keyphasor: bool = True, stated_speed: bool = False,
                 reference_gaps: bool = False, machine_id: str = "field") -> tuple[Record, FieldTruth]:
    """One field record of ``rig`` (perturbed) with its truth and machine metadata."""
    if family not in FAMILIES:
        raise ModelError(f"{family=} must be one of {FAMILIES}")
    direction = float(rng.uniform(0.0, 2 * math.pi))
    discs = [d.station for d in rig.discs]
    unbalance = tuple(Unbalance(station=s, kg_m=unbalance_kg_m, phase_rad=float(rng.uniform(0, 2 * math.pi)))
                      for s in discs) if unbalance_kg_m > 0 else ()
    gear_misalignment = (Misalignment(offset_m=offset_m, angle_rad=angle_rad, orientation_rad=direction)
                         if family == "gear" else Misalignment())
    op = OperatingPoint(speed_hz=speed_hz, misalignment=gear_misalignment, unbalance=unbalance)
    for _ in range(MAX_DRAWS):  # a machine in service runs stably: redraw a rig that would whirl at this speed
        perturbed, factors = perturbed_rig(rig, rng, spread=realism.rig_spread, drive_spread=realism.drive_spread)
        model = build_model(perturbed)
        if solve_periodic(model, op).stable:
            break
    else:
        raise ModelError(f"no stable perturbation of rig {rig.name!r} at {speed_hz * 60:.0f} rpm in {MAX_DRAWS} draws")
    from simulator.integrate import solve_periodic_reference  # scipy.integrate: only when field records are made

    orbit = solve_periodic_reference(model, op, steps_per_rev=realism.steps_per_rev)
    max_order = min(realism.steps_per_rev // 2 - 1, int(0.45 * sample_rate_hz / speed_hz))
    harmonics = _harmonics(orbit.q_fixed, max_order)  # (n_reduced, orders)
    ratio = None
    if family == "flexible":
        harmonics, ratio, scaled = _add_flexible_force(model, speed_hz, harmonics, direction, rng, realism)
        unbalance_kg_m *= scaled
    stable = orbit.spectral_radius < 1.0

    n = int(round(duration_s * sample_rate_hz))
    t = np.arange(n) / sample_rate_hz
    drift = float(rng.uniform(-realism.max_drift_fraction, realism.max_drift_fraction))
    omega = 2 * math.pi * speed_hz
    shaft = float(rng.uniform(0, 2 * math.pi)) + omega * (t + drift * (t**2 / (2.0 * duration_s) - t / 2.0))
    values = _synth(harmonics, shaft)
    noise = realism.noises[int(rng.integers(len(realism.noises)))]
    mains_hz = float(rng.choice([50.0, 60.0]))
    reverse = bool(rng.uniform() < realism.reverse_rotation_probability)
    r = model.full_to_reduced
    keys = channel_keys(model)
    channels: list[Channel] = []
    references: dict[str, float] = {}
    gap_rms = _log_uniform(rng, realism.gap_error_m)
    reference_rms = _log_uniform(rng, realism.reference_gap_error_m)
    for probe in layout.probes:
        body = model.body_index(probe.station, sensor_body(keys, probe.station))  # type: ignore[arg-type]
        x, y = values[r[dof(body, X)]], values[r[dof(body, Y)]]
        pair = (("x", "lateral_x", probe.angle_rad), ("y", "lateral_y", probe.angle_rad + math.pi / 2))
        for suffix, kind, nominal in pair:
            actual = nominal + float(rng.normal(0.0, realism.probe_angle_error_rad))
            gain = float(rng.uniform(1 - realism.gain_spread, 1 + realism.gain_spread))
            gap = float(rng.normal(0.0, gap_rms))
            signal = (gain * (x * math.cos(actual) + y * math.sin(actual)) + gap
                      + _coloured(rng, n, sample_rate_hz, noise.lateral_m, noise, mains_hz))
            stated = -nominal if reverse else nominal  # a machine turning y -> x is the mirror image
            name = f"st{probe.station}_{suffix}"
            channels.append(Channel(name=name, kind=kind, samples=signal, station=probe.station,
                                    probe_angle_rad=stated))
            if reference_gaps:  # a slow-roll reading: the probe's own zero, good to the thermal growth since
                references[name] = gap + float(rng.normal(0.0, reference_rms))
    for station in layout.torsional:
        body = model.body_index(station, sensor_body(keys, station))  # type: ignore[arg-type]
        gain = float(rng.uniform(1 - realism.gain_spread, 1 + realism.gain_spread))
        theta = gain * values[r[dof(body, TH)]] + _coloured(rng, n, sample_rate_hz, noise.torsional_rad, noise,
                                                            mains_hz)
        channels.append(Channel(name=f"st{station}_theta", kind="torsional", samples=theta, station=station))
    dead: tuple[str, ...] = ()
    if len(channels) > 2 and rng.uniform() < realism.dead_channel_probability:
        k = int(rng.integers(len(channels)))
        dead = (channels[k].name,)
        channels.pop(k)
    keyphasor_angle = float(rng.uniform(0, 2 * math.pi))
    if keyphasor:
        jitter = float(rng.uniform(0.0, realism.keyphasor_jitter_rad))
        mark = _keyphasor(shaft - keyphasor_angle, sample_rate_hz, speed_hz, rng, jitter, bool(rng.integers(2)))
        channels.append(Channel(name="keyphasor", kind="keyphasor", samples=mark))
    mean_speed = speed_hz  # the drift is centred on the nominal speed
    record = Record(machine_id=machine_id, sample_rate_hz=sample_rate_hz, channels=tuple(channels),
                    speed_hz=round(mean_speed * 60.0, 1) / 60.0 if stated_speed else None,
                    provenance=(f"simulator.field: {family} coupling, reference path "
                                f"({realism.steps_per_rev} steps/rev)"
                                f", perturbed rig, field sensors",))
    registered_angle = keyphasor_angle + float(rng.normal(0.0, realism.keyphasor_angle_error_rad))
    low, high = (edge * (1.0 + sign * float(rng.uniform(0.0, realism.speed_range_margin)))
                 for edge, sign in zip(speed_range_hz, (-1.0, 1.0), strict=True))
    machine = {"keyphasor_angle_deg": math.degrees(-registered_angle if reverse else registered_angle),
               "rotation": "y_to_x" if reverse else "x_to_y",
               "speed_range_rpm": [low * 60.0, high * 60.0],
               "coupling_stations": [s for c in rig.couplings for s in c.stations]}
    if reference_gaps:
        machine["reference_gaps_um"] = {k: v * 1e6 for k, v in references.items() if k not in dead}
        machine["reference_gap_uncertainty_um"] = realism.registered_reference_gap_error_m * 1e6
    truth = FieldTruth(
        condition=condition, family=family, offset_m=offset_m, angle_rad=angle_rad,
        direction_rad=(-direction if reverse else direction) % (2 * math.pi), unbalance_kg_m=unbalance_kg_m,
        speed_hz=speed_hz, noise=noise, stable=stable, machine=machine, rig_factors=factors, dead_channels=dead,
        flexible_2x_1x=ratio)
    return record, truth


def _log_uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(math.exp(rng.uniform(math.log(bounds[0]), math.log(bounds[1]))))


def _add_flexible_force(model: RigModel, speed_hz: float, harmonics: np.ndarray, direction: float,
                        rng: np.random.Generator, realism: FieldRealism) -> tuple[np.ndarray, float, float]:
    """Add the response to a 2X force along ``direction`` on the coupling's hubs (equal and opposite).

    A flexible coupling's misalignment force is set by the offset and the coupling's stiffness, not by the
    unbalance: the 2X at the coupling's journals is drawn in `FieldRealism.flexible_2x_m` (a misalignment a
    plant would notice), and the unbalance response (linear: the gear mesh is aligned in this family) is
    scaled so that the 2X/1X ratio there falls in `FieldRealism.flexible_2x_1x`. Returns the harmonics, the
    ratio and the factor the unbalance was scaled by.
    """
    force = np.zeros(model.n_full, dtype=complex)
    u = np.array([math.cos(direction), math.sin(direction)])
    meshes = [m for m in model.meshes if m.coupling == 0]
    for sign, mesh in zip((1.0, -1.0), meshes, strict=False):
        for local, comp in ((X, 0), (Y, 1)):
            force[dof(mesh.hub, local)] += sign * u[comp]
    response = _aligned_receptance_2x(model, speed_hz, force)  # per newton, reduced coordinates
    rows = _coupling_probe_rows(model)
    first = float(np.max(np.abs(harmonics[rows, 1])))
    per_newton = float(np.max(np.abs(response[rows])))
    low, high = realism.flexible_2x_m
    second = float(math.exp(rng.uniform(math.log(low), math.log(high))))
    ratio = float(rng.uniform(*realism.flexible_2x_1x))
    unbalance_scale = second / ratio / first if first > 0 else 1.0
    out = harmonics * unbalance_scale
    if per_newton > 0:
        out[:, 2] += second / per_newton * response * np.exp(1j * rng.uniform(0, 2 * math.pi))
    return out, ratio, unbalance_scale
