"""diagnose(record, bases) -> Diagnosis: the single orchestration entry point of the diagnostics.

Steps: the machine's frame (`machine`) -> shaft angle (`speed`) -> order analysis with noise floors
(`orders`) -> evidence and ISO zones (`evidence`) -> the model tier: condition fits, probabilities,
estimates and detection limits (`fit`) -> its adequacy -> the model-free tier (`rules`) where the model
cannot answer -> the verdict.

Which tier answers, and why, is part of every diagnosis (``method``, ``tier_reason``):

- ``model``: a plausible fit of the rig model (the best, or one of at least `plausible_probability`)
  explains at least `min_explained_fraction` of the record's signal energy above noise, and the best
  leaves no misalignment indicator mostly unexplained. Its probabilities are the
  models' posterior; offset and angle come with 95 % intervals. Where the rules disagree with it, the
  confidence is lowered and a warning says which rule.
- ``model-free``: no rig model, a speed outside the library, or a model that leaves the record unexplained;
  the rules classify with a stated, lower confidence and no magnitude.
- ``unknown`` is the condition when neither tier explains the record.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

from diagnostics.bases import Bases
from diagnostics.config import DEFAULT_CONFIG, DiagnosticsConfig
from diagnostics.errors import DiagnosticsError
from diagnostics.evidence import EvidenceItem, Severity, collect_evidence
from diagnostics.fit import ConditionFit, FitResult, fit_conditions
from diagnostics.library import CONDITIONS, MISALIGNED_CONDITIONS
from diagnostics.machine import MachineContext
from diagnostics.orders import OrderSpectrum, order_analysis
from diagnostics.records import Record
from diagnostics.rules import RuleVerdict, model_free_verdict, unexplained_indicators
from diagnostics.signatures import sensor_body
from diagnostics.speed import ShaftAngle, shaft_angle

__all__ = ["DIAGNOSIS_SCHEMA", "METHODS", "BasesProvider", "Diagnosis", "Interval", "diagnose"]

DIAGNOSIS_SCHEMA = "couplingdx.diagnosis/1"
METHODS = ("model", "model-free")
DISAGREEMENT_FACTOR = 0.7


class BasesProvider(Protocol):
    """Anything that gives the basis responses at a speed (a library's table, or the simulator)."""

    def at(self, speed_hz: float) -> Bases: ...


@dataclass(frozen=True)
class Interval:
    """An estimate with its 95 % interval (SI)."""

    estimate: float
    low: float
    high: float

    def to_dict(self) -> dict[str, float]:
        return {"estimate": self.estimate, "low": self.low, "high": self.high}


NO_INTERVAL = Interval(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Diagnosis:
    """The verdict on one record, with everything that supports it."""

    machine_id: str
    condition: str
    confidence: float
    probabilities: dict[str, float]
    method: str
    """Which tier answered: 'model' or 'model-free' (`METHODS`)."""
    tier_reason: str
    speed: ShaftAngle
    speed_hz: float
    offset_m: Interval
    angle_rad: Interval
    direction_rad: float | None
    """Direction of the misalignment from vertical towards horizontal (fixed frame), when a model gives one."""
    direction_sigma_rad: float | None
    detection_offset_m: float
    detection_angle_rad: float
    severity: Severity
    evidence: tuple[EvidenceItem, ...]
    spectra: tuple[OrderSpectrum, ...]
    fit: FitResult | None
    warnings: tuple[str, ...]
    library: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    direction_modulo_rad: float = 2 * math.pi
    """The direction is known modulo this: 2 pi, or pi (only the axis) when a record without a keyphasor
    cannot tell the direction from its opposite."""
    suspected: str | None = None
    """A misalignment class the model prefers whose fitted magnitude is below this record's detection limit:
    the verdict is the simpler class (with its own, possibly low, probability); a dashboard flags this."""

    def to_dict(self) -> dict[str, Any]:
        """The ``couplingdx.diagnosis/1`` document."""
        best = self.fit.fits.get(self.condition) if self.fit is not None else None
        if best is None and self.fit is not None:
            best = self.fit.fits[self.fit.best]
        model: dict[str, list[float]] = {s.channel: [0.0] * len(s.orders) for s in self.spectra}
        if best is not None and self.fit is not None:
            for (channel, order), value in zip(self.fit.rows, best.prediction, strict=True):
                model[channel][order] = float(abs(value))
        fit: dict[str, Any] = {"p_value": None, "explained_fraction": None, "explained_fraction_strict": None,
                               "chi2": None, "dof": None, "model_error_static": None,
                               "model_error": None, "start_phase_rad": None}
        if self.fit is not None and best is not None:
            fit = {"p_value": self.fit.p_value, "explained_fraction": self.fit.explained_fraction,
                   "explained_fraction_strict": self.fit.explained_fraction_strict, "chi2": best.chi2,
                   "dof": best.dof, "model_error": best.model_error, "model_error_static": best.model_error_static,
                   "start_phase_rad": best.start_phase_rad,
                   "static_gaps": dict(self.fit.observations.static_notes)}
        return _json_safe({
            "schema": DIAGNOSIS_SCHEMA,
            "machine_id": self.machine_id,
            "condition": self.condition,
            "confidence": self.confidence,
            "probabilities": self.probabilities,
            "method": self.method,
            "tier_reason": self.tier_reason,
            "suspected": None if self.suspected is None else
            {"condition": self.suspected, "probability": self.probabilities.get(self.suspected, 0.0)},
            "speed_hz": {"value": self.speed_hz, "source": self.speed.source, "uncertainty": self.speed.uncertainty_hz,
                         "drift_hz_s": self.speed.drift_hz_s},
            "offset_m": self.offset_m.to_dict(),
            "angle_rad": self.angle_rad.to_dict(),
            "direction_rad": None if self.direction_rad is None else
            {"estimate": self.direction_rad, "sigma": _finite(self.direction_sigma_rad or math.inf),
             "modulo_rad": self.direction_modulo_rad},
            "detection_limit": {"offset_m": _finite(self.detection_offset_m),
                                "angle_rad": _finite(self.detection_angle_rad)},
            "severity": {"zone": self.severity.zone, "channel": self.severity.channel,
                         "pk_pk_m": self.severity.pk_pk_m, "zones": self.severity.zones,
                         "boundaries_m": {"A/B": self.severity.boundaries_m[0], "B/C": self.severity.boundaries_m[1],
                                          "C/D": self.severity.boundaries_m[2]},
                         "standard": "ISO 7919-3 / ISO 20816 shaft relative displacement, peak-to-peak"},
            "evidence": [e.to_dict() for e in self.evidence],
            "harmonics": {s.channel: {"kind": s.kind, "station": s.station, "orders": list(s.orders),
                                      "amplitude": s.amplitude.tolist(), "phase_rad": s.phase_rad.tolist(),
                                      "noise_floor": s.sigma.tolist(), "pk_pk": s.pk_pk,
                                      "model_amplitude": model[s.channel]} for s in self.spectra},
            "fit": fit,
            "warnings": list(self.warnings),
            "library": self.library,
            "wall_s": self.wall_s,
        })


def _json_safe(value: Any) -> Any:
    """The document with every non-finite number as null (JSON has no infinity or NaN)."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _interval(value: float, sigma: float, included: bool, limit: float) -> Interval:
    if not included or not math.isfinite(sigma):
        return Interval(0.0, 0.0, limit if math.isfinite(limit) else 0.0)
    return Interval(value, max(0.0, value - 1.96 * sigma), value + 1.96 * sigma)


def _in_model_frame(record: Record, machine: MachineContext) -> Record:
    """The record as the model's frame sees it: a shaft turning y -> x is mirrored (probe angles negated)."""
    if not machine.mirrored:
        return record
    channels = []
    for c in record.channels:
        if c.kind.startswith("lateral"):
            angle = c.probe_angle_rad if c.probe_angle_rad is not None else (0.0 if c.kind == "lateral_x"
                                                                             else math.pi / 2)
            c = replace(c, probe_angle_rad=-angle)
        channels.append(c)
    return replace(record, channels=tuple(channels))


def _speed_range(machine: MachineContext, bases: BasesProvider | None, config: DiagnosticsConfig
                 ) -> tuple[float, float] | None:
    if machine.speed_range_hz is not None:
        return machine.speed_range_hz
    library_range = getattr(bases, "speed_range_hz", None)
    if library_range is None:
        return None
    low, high = library_range
    return low * (1 - config.speed_range_margin), high * (1 + config.speed_range_margin)


def diagnose(record: Record, bases: BasesProvider | None, *, machine: MachineContext | None = None,
             coupling_stations: tuple[int, ...] = (), library: dict[str, Any] | None = None,
             config: DiagnosticsConfig = DEFAULT_CONFIG) -> Diagnosis:
    """Diagnose one record against the basis responses of its machine's rig (``bases`` None: model-free only).

    ``machine`` carries the machine's metadata (speed range, keyphasor angle, rotation, reference gaps,
    coupling stations); ``coupling_stations`` is a shorthand when that is all there is.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):  # small matrices: threads only add overhead
        return _diagnose(record, bases, machine, coupling_stations, library, config)


def _diagnose(record: Record, bases: BasesProvider | None, machine: MachineContext | None,
              coupling_stations: tuple[int, ...], library: dict[str, Any] | None,
              config: DiagnosticsConfig) -> Diagnosis:
    started = time.perf_counter()
    warnings: list[str] = list(record.warnings)
    if machine is None:
        machine = MachineContext(coupling_stations=coupling_stations)
    elif coupling_stations and not machine.coupling_stations:
        machine = replace(machine, coupling_stations=coupling_stations)
    record = _in_model_frame(record, machine)
    angle = shaft_angle(record, config, speed_range_hz=_speed_range(machine, bases, config),
                        keyphasor_angle_rad=-machine.keyphasor_angle_rad if machine.mirrored
                        else machine.keyphasor_angle_rad)
    warnings += angle.warnings
    if angle.source == "spectrum":
        warnings.append(f"no keyphasor and no stated speed: speed estimated from the spectrum "
                        f"({angle.mean_speed_hz(record.duration_s) * 60:.1f} +- {angle.uncertainty_hz * 60:.2g} rpm); "
                        "start phase fitted")
    elif not angle.phase_known:
        warnings.append("no keyphasor: the start phase is fitted as a nuisance")
    spectra = order_analysis(record, angle, config)
    speed = angle.mean_speed_hz(record.duration_s)
    evidence, severity = collect_evidence(spectra, speed, machine, config)
    rules = model_free_verdict(spectra, evidence, config)

    fit: FitResult | None = None
    modelled = spectra
    model_reason = "no rig model for this machine"
    if bases is not None:
        try:
            at_speed = bases.at(speed)
        except DiagnosticsError as exc:
            model_reason = str(exc)
        else:
            modelled = _on_the_rig(spectra, at_speed, warnings)
            if modelled:
                fit = fit_conditions(modelled, at_speed, phase_known=angle.phase_known, machine=machine,
                                     phase_error_rad=angle.phase_error_rad, config=config)
            else:
                model_reason = "no channel of the record is at a station the rig model has"
    adequate, model_reason = _adequacy(fit, modelled, machine, config, model_reason)
    if fit is not None:
        _fit_warnings(fit, config, warnings)
    if adequate and fit is not None:
        verdict = _model_verdict(fit, rules, evidence, config, warnings, model_reason)
    else:
        verdict = _rules_verdict(rules, model_reason, warnings)
    condition, confidence, probabilities, method, reason, chosen, suspected = verdict
    offset = angle_est = NO_INTERVAL
    direction = direction_sigma = None
    modulo = 2 * math.pi
    detect_a = fit.detection_offset_m if fit is not None else math.inf
    detect_phi = fit.detection_angle_rad if fit is not None else math.inf
    if method == "model" and chosen is not None and fit is not None:
        offset = _interval(abs(chosen.offset_m), chosen.offset_sigma_m,
                           condition in ("parallel_misalignment", "combined_misalignment"), detect_a)
        angle_est = _interval(abs(chosen.angle_rad), chosen.angle_sigma_rad,
                              condition in ("angular_misalignment", "combined_misalignment"), detect_phi)
        if condition in MISALIGNED_CONDITIONS:
            direction, direction_sigma, modulo = _direction(chosen, condition, machine, config, warnings)
        if condition in ("healthy", "unbalance"):
            warnings.append(f"no misalignment detected: this record would reveal an offset above "
                            f"{_text(detect_a, 1e3, 'mm')} or an angle above {_text(detect_phi, 1e3, 'mrad')} "
                            "in any direction")
    elif method == "model-free" and condition in MISALIGNED_CONDITIONS:
        warnings.append("model-free verdict: no magnitude is given (only a model backs one)")
    return Diagnosis(
        machine_id=record.machine_id, condition=condition, confidence=confidence, probabilities=probabilities,
        method=method, tier_reason=reason, speed=angle, speed_hz=speed, offset_m=offset, angle_rad=angle_est,
        direction_rad=direction, direction_sigma_rad=direction_sigma, detection_offset_m=detect_a,
        detection_angle_rad=detect_phi, severity=severity, evidence=tuple(evidence), spectra=spectra, fit=fit,
        warnings=tuple(warnings), library=library or {}, wall_s=time.perf_counter() - started,
        direction_modulo_rad=modulo, suspected=suspected,
    )


def _on_the_rig(spectra: tuple[OrderSpectrum, ...], bases: Bases, warnings: list[str]
                ) -> tuple[OrderSpectrum, ...]:
    """The channels the rig model has a sensor body for; the others are left out of the fit with a warning
    (a probe on a station the rig file does not describe says nothing the model can compare)."""
    keys = list(bases.channels)
    on_rig = [s.station is not None and sensor_body(keys, s.station) is not None for s in spectra]
    kept = tuple(s for s, ok in zip(spectra, on_rig, strict=True) if ok)
    left = [f"{s.channel} (station {s.station})" for s, ok in zip(spectra, on_rig, strict=True) if not ok]
    if left:
        warnings.append("left out of the model fit, at no station of the rig model: " + ", ".join(left)
                        + "; the rules still read them")
    return kept


def _adequacy(fit: FitResult | None, spectra: tuple[OrderSpectrum, ...], machine: MachineContext,
              config: DiagnosticsConfig, reason: str) -> tuple[bool, str]:
    """Whether the model tier may answer, and why (not)."""
    if fit is None:
        return False, reason
    best = fit.fits[fit.best]
    plausible = [c for c in CONDITIONS if fit.probabilities[c] >= config.plausible_probability] or [fit.best]
    explaining = max(plausible, key=fit.explained_fractions.__getitem__)
    explained = fit.explained_fractions[explaining]
    if explained < config.min_explained_fraction:
        return False, (f"the rig model's best fit ({fit.best}) explains {100 * fit.explained_fraction:.0f} % of the "
                       f"record's signal above noise, and no plausible fit more than {100 * explained:.0f} % "
                       f"(less than {100 * config.min_explained_fraction:.0f} %)")
    left = unexplained_indicators(spectra, fit.rows, best.prediction, machine, config)
    if left:
        return False, "the rig model leaves misalignment indicators unexplained: " + "; ".join(left)
    which = ("best fit" if explaining == fit.best
             else f"{explaining} fit (probability {fit.probabilities[explaining]:.2f})")
    return True, f"the rig model's {which} explains {100 * explained:.0f} % of the record's signal above noise"


def _fit_warnings(fit: FitResult, config: DiagnosticsConfig, warnings: list[str]) -> None:
    best = fit.fits[fit.best]
    if fit.p_value < config.fit_p_value_warning:
        warnings.append(f"the rig model does not fit this record to within its noise (p = {fit.p_value:.2g} at a "
                        f"{100 * config.model_error:g} % model error): model errors of {100 * best.model_error:.2g} % "
                        f"(orders) and {100 * best.model_error_static:.2g} % (static shift) were inferred, and the "
                        "intervals include them")
    notes = fit.observations.static_notes
    if notes:
        groups: dict[str, list[str]] = {}
        for channel, treatment in notes:
            groups.setdefault(treatment, []).append(channel)
        warnings.append("static gaps (order 0): " + "; ".join(f"{treatment}: {', '.join(channels)}"
                                                               for treatment, channels in groups.items()))


Verdict = tuple[str, float, dict[str, float], str, str, ConditionFit | None, str | None]
"""condition, confidence, probabilities, method, tier reason, the fit behind it, the suspected class."""


def _model_verdict(fit: FitResult, rules: RuleVerdict, evidence: list[EvidenceItem], config: DiagnosticsConfig,
                   warnings: list[str], reason: str) -> Verdict:
    probabilities = dict(fit.probabilities)
    probabilities["unknown"] = 0.0
    _fold_unobservable(probabilities, fit, config, warnings)
    condition = max(CONDITIONS, key=probabilities.__getitem__)
    gated, demoted = _gate(condition, fit, probabilities)
    suspected = None
    if demoted:  # the fallback keeps its own probability: the suspected class's mass stays where it is
        warnings.append(demoted)
        condition, suspected = gated, condition
    confidence = probabilities[condition]
    model_misaligned = condition in MISALIGNED_CONDITIONS
    rules_misaligned = rules.condition in MISALIGNED_CONDITIONS
    if rules_misaligned != model_misaligned:
        confidence *= DISAGREEMENT_FACTOR
        fired = sorted({e.rule for e in evidence if e.supports == "misalignment"})
        warnings.append(
            "the rule-based evidence disagrees with the model: "
            + (f"rules {', '.join(fired)} suggest misalignment" if rules_misaligned
               else "no rule fires although the model finds misalignment")
            + f"; confidence lowered by {DISAGREEMENT_FACTOR:g}x")
    return condition, confidence, probabilities, "model", reason, fit.fits.get(condition), suspected


def _fold_unobservable(probabilities: dict[str, float], fit: FitResult, config: DiagnosticsConfig,
                       warnings: list[str]) -> None:
    """A class whose component this layout cannot see at any plausible size (a detection limit beyond the
    prior's bound) is not reported: the record says nothing for or against it. Its probability is counted
    as unknown, not given to the simpler class, whose confidence would otherwise claim the absence of what
    the layout cannot see."""
    blind = {"offset": fit.detection_offset_m > config.max_offset_m,
             "angle": fit.detection_angle_rad > config.max_angle_rad}
    if not any(blind.values()):
        return
    unseen = {"parallel_misalignment": blind["offset"], "angular_misalignment": blind["angle"],
              "combined_misalignment": blind["offset"] or blind["angle"]}
    for condition, hidden in unseen.items():
        if hidden:
            probabilities["unknown"] += probabilities[condition]
            probabilities[condition] = 0.0
    parts = [f"an {name} (detection limit {_text(limit, 1e3, unit)})" for name, limit, unit, on in (
        ("offset", fit.detection_offset_m, "mm", blind["offset"]), ("angle", fit.detection_angle_rad, "mrad",
                                                                    blind["angle"])) if on]
    warnings.append(f"this layout cannot see {' or '.join(parts)} at any plausible size: the classes that need one "
                    "are not reported and their probability is counted as unknown")


def _rules_verdict(rules: RuleVerdict, model_reason: str, warnings: list[str]) -> Verdict:
    probabilities = dict.fromkeys((*CONDITIONS, "unknown"), 0.0)
    probabilities[rules.condition] = rules.confidence
    if rules.condition == "unknown":  # the rest is spread evenly: nothing is established about any condition
        for c in CONDITIONS:
            probabilities[c] = (1.0 - rules.confidence) / len(CONDITIONS)
        warnings.append(f"neither the rig model nor the rules explain this record: {model_reason}; {rules.reason}")
    else:
        probabilities["unknown"] = 1.0 - rules.confidence  # what the rules cannot establish
        warnings.append(f"model-free verdict ({rules.reason}) because {model_reason}")
    return (rules.condition, rules.confidence, probabilities, "model-free", f"{model_reason}; {rules.reason}", None,
            None)


def _direction(fit: ConditionFit, condition: str, machine: MachineContext, config: DiagnosticsConfig,
               warnings: list[str]) -> tuple[float | None, float | None, float]:
    """Direction of the misalignment (fixed frame, from vertical towards horizontal) in [0, 2 pi), its sigma and
    the modulo it is known to: pi (the axis, in [0, pi)) when the mirrored mode of a record without a
    keyphasor fits within `direction_ambiguity_chi2`. The angle's sign relative to the offset is the same in
    both modes, so it is kept either way. None when the record does not determine even the axis (its 95 %
    interval spans the half-turn: torsional sensors alone without a keyphasor, whose phases turn with the
    direction as with a start phase)."""
    if not math.isfinite(fit.direction_sigma_rad) or 1.96 * fit.direction_sigma_rad >= math.pi / 2:
        warnings.append(f"the misalignment's direction is not determined by this record (its 95 % interval, "
                        f"+-{math.degrees(1.96 * fit.direction_sigma_rad):.0f} deg, spans the half-turn): "
                        "not reported")
        return None, None, 2 * math.pi
    lead = fit.offset_m if condition != "angular_misalignment" else fit.angle_rad
    psi = fit.direction_rad + (math.pi if lead < 0 else 0.0)
    if machine.mirrored:
        psi = -psi
    if fit.mirror_delta_chi2 >= config.direction_ambiguity_chi2:
        return psi % (2 * math.pi), fit.direction_sigma_rad, 2 * math.pi
    relative = ""
    if condition == "combined_misalignment" and fit.offset_m and fit.angle_rad:
        relative = ("; the angle's sign relative to the offset is known: "
                    + ("the same" if (fit.offset_m > 0) == (fit.angle_rad > 0) else "opposite"))
    warnings.append(f"no keyphasor: the misalignment's direction cannot be told from its opposite (the mirrored "
                    f"mode, direction and start phase + 180 deg, fits within chi2 {fit.mirror_delta_chi2:.2g} < "
                    f"{config.direction_ambiguity_chi2:g}); only its axis, {math.degrees(psi % math.pi):.0f} deg "
                    f"modulo 180 deg, is reported{relative}")
    return psi % math.pi, fit.direction_sigma_rad, math.pi


def _gate(condition: str, fit: FitResult, probabilities: dict[str, float]) -> tuple[str, str]:
    """Report a misalignment component only above its detection limit; else fall back to the likeliest simpler
    class, which keeps its own probability (the warning says what is suspected and how likely it is)."""
    chosen = fit.fits.get(condition)
    if chosen is None or condition not in MISALIGNED_CONDITIONS:
        return condition, ""
    offset_ok = abs(chosen.offset_m) >= fit.detection_offset_at_fit_m
    angle_ok = abs(chosen.angle_rad) >= fit.detection_angle_at_fit_rad
    needs = {"parallel_misalignment": (True, False), "angular_misalignment": (False, True),
             "combined_misalignment": (True, True)}[condition]
    if (not needs[0] or offset_ok) and (not needs[1] or angle_ok):
        return condition, ""
    allowed = ["healthy", "unbalance"]
    if offset_ok and needs[0]:
        allowed.append("parallel_misalignment")
    if angle_ok and needs[1]:
        allowed.append("angular_misalignment")
    fallback = max(allowed, key=probabilities.__getitem__)
    parts = [name for name, ok, need in (("offset", offset_ok, needs[0]), ("angle", angle_ok, needs[1]))
             if need and not ok]
    return fallback, (f"{condition} suspected, below the detection limit: the best fit (probability "
                      f"{probabilities[condition]:.2f}) needs {' and '.join(f'an {p}' for p in parts)} below this "
                      f"record's detection limit; reported as {fallback} with its own probability "
                      f"({probabilities[fallback]:.2f})")


def _text(value: float, scale: float, unit: str) -> str:
    return f"{value * scale:.3g} {unit}" if math.isfinite(value) else "any size (the layout cannot see it)"

