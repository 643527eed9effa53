"""diagnose(): the conditions, nuisances, detection limits, both tiers, machine metadata and the document."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from diagnostics.config import DiagnosticsConfig
from diagnostics.machine import MachineContext
from diagnostics.pipeline import DIAGNOSIS_SCHEMA, diagnose
from diagnostics.records import Channel, Record
from simulator.config import Misalignment, OperatingPoint, Unbalance
from simulator.sensors import NoiseSpec, ProbePair, SensorLayout, synthesize_record
from simulator.sweep import Grid, build_library

NOISE = NoiseSpec(lateral_m=0.2e-6, torsional_rad=1e-6, gap_m=0.3e-6)
SPEED_HZ = 47.3
COUPLING = (4, 5)


@pytest.fixture(scope="module")
def bases(paper_rig):
    library, _ = build_library(paper_rig, Grid(speed_hz=(45.0, 50.0)), workers=1, basis_step_hz=0.5)
    return library.bases()


def _op(offset_m=0.0, angle_rad=0.0, unbalance=0.0, orientation_rad=0.0, speed_hz=SPEED_HZ):
    return OperatingPoint(
        speed_hz=speed_hz,
        misalignment=Misalignment(offset_m=offset_m, angle_rad=angle_rad, orientation_rad=orientation_rad),
        unbalance=tuple(Unbalance(station=s, kg_m=unbalance, phase_rad=p) for s, p in ((2, 0.4), (7, 2.1)))
        if unbalance else ())


def _layout(rig, name):
    return SensorLayout.full(rig) if name == "full" else SensorLayout.lateral_only(rig)


def _record(rig, op, layout="full", seed=0, noise=NOISE, **kw):
    layout = _layout(rig, layout) if isinstance(layout, str) else layout
    return synthesize_record(rig, op, layout, sample_rate_hz=4000.0, duration_s=1.5, noise=noise,
                             rng=np.random.default_rng(seed), **kw)[0]


def _referenced(record, uncertainty_m=0.3e-6, **kw):
    """Machine metadata with slow-roll reference gaps: the synthetic probes' zero is the model's."""
    gaps = {c.name: 0.0 for c in record.channels if c.kind.startswith("lateral")}
    return MachineContext(reference_gaps_m=gaps, reference_gap_uncertainty_m=uncertainty_m,
                          coupling_stations=COUPLING, **kw)


def _with(record, extra):
    """The record with ``extra(channel, t)`` added to every channel."""
    t = np.arange(record.n_samples) / record.sample_rate_hz
    channels = tuple(dataclasses.replace(c, samples=c.samples + extra(c, t)) for c in record.channels)
    return dataclasses.replace(record, channels=channels)


CASES = [
    ("healthy", _op()),
    ("unbalance", _op(unbalance=1e-3)),
    ("parallel_misalignment", _op(offset_m=0.15e-3, unbalance=1e-3)),
    ("angular_misalignment", _op(angle_rad=3.0e-3, unbalance=1e-3)),
    ("combined_misalignment", _op(offset_m=0.3e-3, angle_rad=6.0e-3, unbalance=0.5e-3)),
]


@pytest.mark.parametrize(("condition", "op"), CASES, ids=[c for c, _ in CASES])
def test_each_condition_is_recognised_with_its_size(paper_rig, bases, condition, op):
    d = diagnose(_record(paper_rig, op), bases, coupling_stations=COUPLING)
    assert d.condition == condition and d.method == "model"
    assert d.confidence > 0.9
    assert sum(d.probabilities.values()) == pytest.approx(1.0)
    truth_a, truth_phi = op.misalignment.offset_m, op.misalignment.angle_rad
    if truth_a:
        assert d.offset_m.low <= truth_a <= d.offset_m.high
        assert d.offset_m.estimate == pytest.approx(truth_a, rel=0.1)
    if truth_phi:
        assert d.angle_rad.low <= truth_phi <= d.angle_rad.high
        assert d.angle_rad.estimate == pytest.approx(truth_phi, rel=0.1)
    if condition in ("healthy", "unbalance"):
        assert d.offset_m.estimate == 0 and d.offset_m.high == pytest.approx(d.detection_offset_m)
        assert d.direction_rad is None
        assert any("no misalignment detected" in w for w in d.warnings)
    else:
        assert abs(math.remainder(d.direction_rad, 2 * math.pi)) < math.radians(5)


@pytest.mark.parametrize("orientation_deg", [90.0, 135.0, 250.0])
def test_the_misalignment_direction_is_fitted(paper_rig, bases, orientation_deg):
    """An offset along y (or any direction) is no longer outside the model: magnitude and direction come back."""
    op = _op(offset_m=0.2e-3, angle_rad=4.4e-3, unbalance=0.5e-3, orientation_rad=math.radians(orientation_deg))
    d = diagnose(_record(paper_rig, op), bases, coupling_stations=COUPLING)
    assert d.condition == "combined_misalignment" and d.method == "model"
    assert d.offset_m.estimate == pytest.approx(0.2e-3, rel=0.05)
    assert d.angle_rad.estimate == pytest.approx(4.4e-3, rel=0.1)
    error = math.remainder(d.direction_rad - math.radians(orientation_deg), 2 * math.pi)
    assert abs(error) < math.radians(3) + 3 * d.direction_sigma_rad


def test_lateral_only_layout_cannot_see_a_small_offset_and_says_so(paper_rig, bases):
    record = _record(paper_rig, _op(offset_m=0.1e-3, unbalance=1e-3), layout="lateral")
    d = diagnose(record, bases, machine=_referenced(record))
    assert d.condition in ("healthy", "unbalance")
    assert d.detection_offset_m > 0.1e-3  # the truth is below what this layout reveals
    assert d.offset_m.high >= 0.1e-3
    full = _record(paper_rig, _op(offset_m=0.1e-3, unbalance=1e-3))
    assert diagnose(full, bases, machine=_referenced(full)).detection_offset_m < 0.01 * d.detection_offset_m


def test_without_keyphasor_the_start_phase_is_a_nuisance(paper_rig, bases):
    layout = SensorLayout(probes=SensorLayout.full(paper_rig).probes, torsional=(2, 4, 5, 7), keyphasor=False)
    op = _op(offset_m=0.2e-3, angle_rad=4.4e-3, unbalance=1e-3)
    record, _ = synthesize_record(paper_rig, op, layout, sample_rate_hz=4000.0, duration_s=1.5, noise=NOISE,
                                  rng=np.random.default_rng(3), known_speed=True)
    d = diagnose(record, bases)
    assert d.condition == "combined_misalignment"
    assert d.offset_m.estimate == pytest.approx(0.2e-3, rel=0.05)
    assert any("start phase is fitted" in w for w in d.warnings)
    unknown_speed = Record(machine_id="x", sample_rate_hz=record.sample_rate_hz, channels=record.channels)
    d2 = diagnose(unknown_speed, bases)
    assert d2.speed.source == "spectrum" and abs(d2.speed_hz - SPEED_HZ) < 5 * d2.speed.uncertainty_hz + 1e-6
    assert d2.condition == "combined_misalignment"


def test_a_strong_unmodelled_2x_at_the_coupling_is_read_by_the_rules(paper_rig, bases):
    """A flexible coupling's dominant 2X: the rig model cannot explain it, the model-free tier calls it what a
    plant engineer would (misalignment), with a stated lower confidence and no magnitude."""
    record = _with(_record(paper_rig, _op(unbalance=1e-3)), lambda c, t: 20e-6 * np.cos(
        2 * 2 * math.pi * SPEED_HZ * t + (c.station or 0)) if c.kind.startswith("lateral") else 0.0)
    d = diagnose(record, bases, coupling_stations=COUPLING)
    assert d.method == "model-free" and d.condition == "parallel_misalignment"
    assert 0.5 <= d.confidence <= 0.75 and d.probabilities["unknown"] == pytest.approx(1 - d.confidence)
    assert d.offset_m.estimate == 0.0 and d.direction_rad is None
    assert "lateral_2x_1x" in d.tier_reason
    assert any("model-free verdict" in w for w in d.warnings)


def test_a_pattern_neither_tier_explains_is_unknown(paper_rig, bases):
    record = _with(_record(paper_rig, _op(unbalance=1e-3), layout="lateral"), lambda c, t: 20e-6 * np.cos(
        3 * 2 * math.pi * SPEED_HZ * t + (c.station or 0)))  # a strong 3X everywhere: no rule covers it
    d = diagnose(record, bases, coupling_stations=COUPLING)
    assert d.condition == "unknown" and d.method == "model-free"
    assert d.confidence < 0.5  # never a confident unknown
    assert "3X" in d.tier_reason
    assert any("neither the rig model nor the rules explain" in w for w in d.warnings)


def test_unmodelled_lines_far_below_any_misalignment_signature_leave_the_verdict_alone(paper_rig, bases):
    """Torsional 2X/4X/6X of 30 nrad (an independent implementation's instantaneous line of centres) against a
    lab noise of 10 nrad: inside the model-error floor, so no 'unknown'; with the floor removed, they would be
    evidence the model fails."""
    lab = NoiseSpec(lateral_m=1e-9, torsional_rad=10e-9, gap_m=0.3e-6)
    base = _record(paper_rig, _op(unbalance=1e-3), noise=lab, seed=4)
    record = _with(base, lambda c, t: sum(30e-9 * np.cos(k * 2 * math.pi * SPEED_HZ * t + k) for k in (2, 4, 6))
                   if c.kind == "torsional" else 0.0)
    d = diagnose(record, bases, coupling_stations=COUPLING)
    assert d.condition == "unbalance" and d.method == "model"
    strict = DiagnosticsConfig(floor_torsional_rad=0.0, floor_lateral_m=0.0)
    assert diagnose(record, bases, coupling_stations=COUPLING, config=strict).fit.explained_fraction < \
        d.fit.explained_fraction


def test_a_rig_that_is_30_percent_off_still_fits_with_a_stated_model_error(paper_rig, bases):
    """Bearings 30 % stiffer and 30 % less damped than the library's rig: the 1X of a large unbalance no longer
    fits to its noise, the fit infers the model error, and the offset's interval carries it."""
    data = paper_rig.model_dump()
    for bearing in data["bearings"]:
        bearing["stiffness_n_m"] = [[1.3 * v for v in row] for row in bearing["stiffness_n_m"]]
        bearing["damping_n_s_m"] = [[0.7 * v for v in row] for row in bearing["damping_n_s_m"]]
    other = type(paper_rig).from_mapping(data)
    d = diagnose(_record(other, _op(offset_m=0.2e-3, unbalance=5e-3), seed=7), bases, coupling_stations=COUPLING)
    assert d.method == "model" and d.condition == "parallel_misalignment"
    fit = d.fit.fits[d.condition]
    assert fit.model_error > 0.03
    assert d.to_dict()["fit"]["model_error"] == fit.model_error
    assert d.offset_m.low <= 0.2e-3 <= d.offset_m.high
    assert d.offset_m.high - d.offset_m.low > 2 * 1.96 * fit.model_error * 0.2e-3 * 0.9  # the systematic part


def test_the_static_gap_is_used_against_a_reference_only(paper_rig, bases):
    """A healthy lateral record with a 10 um error on every gap: unreferenced, order 0 has its realistic
    uncertainty and the verdict stays healthy; a raw installation gap is left out, and the diagnosis says so."""
    record = _record(paper_rig, _op(unbalance=1e-3), layout="lateral", seed=5)
    shifted = _with(record, lambda c, t: 10e-6 if c.kind.startswith("lateral") else 0.0)
    d = diagnose(shifted, bases, coupling_stations=COUPLING)
    assert d.condition in ("healthy", "unbalance")
    assert any("unreferenced" in w for w in d.warnings)
    raw = _with(record, lambda c, t: 1.0e-3 if c.kind.startswith("lateral") else 0.0)
    d_raw = diagnose(raw, bases, coupling_stations=COUPLING)
    assert d_raw.condition in ("healthy", "unbalance") and any("installation gap" in w for w in d_raw.warnings)


def test_an_angle_seen_by_lateral_probes_needs_reference_gaps(paper_rig, bases):
    record = _record(paper_rig, _op(angle_rad=6e-3, unbalance=1e-3), layout="lateral", seed=6)
    referenced = diagnose(record, bases, machine=_referenced(record))
    assert referenced.condition == "angular_misalignment"
    assert referenced.angle_rad.estimate == pytest.approx(6e-3, rel=0.1)
    unreferenced = diagnose(record, bases, coupling_stations=COUPLING)
    assert unreferenced.detection_angle_rad > 5 * referenced.detection_angle_rad


def test_disagreeing_rules_lower_the_confidence(paper_rig, bases):
    """An offset the model detects from every torsional line together, below what the torsional rule sees."""
    op = _op(offset_m=3e-6, unbalance=1e-3)
    layout = SensorLayout(probes=SensorLayout.lateral_only(paper_rig).probes, torsional=(2, 4, 5, 7))
    noisy = NoiseSpec(lateral_m=0.2e-6, torsional_rad=5e-6, gap_m=0.3e-6)
    d = diagnose(_record(paper_rig, op, layout=layout, seed=7, noise=noisy), bases, coupling_stations=COUPLING)
    assert d.method == "model" and d.condition == "parallel_misalignment"
    assert not any(e.supports == "misalignment" for e in d.evidence)
    assert d.confidence == pytest.approx(0.7 * d.probabilities["parallel_misalignment"])
    assert any("no rule fires although the model finds misalignment" in w for w in d.warnings)


def test_a_machine_without_a_rig_model_is_diagnosed_by_the_rules(paper_rig):
    unbalanced = diagnose(_record(paper_rig, _op(unbalance=1e-3), layout="lateral"), None, coupling_stations=COUPLING)
    assert unbalanced.method == "model-free" and unbalanced.condition == "unbalance"
    assert "no rig model" in unbalanced.tier_reason
    assert unbalanced.fit is None and unbalanced.to_dict()["fit"]["p_value"] is None


def test_a_speed_outside_the_library_falls_back_to_the_rules(paper_rig, bases):
    record = _record(paper_rig, _op(unbalance=1e-3, speed_hz=55.0), layout="lateral")
    d = diagnose(record, bases, coupling_stations=COUPLING)
    assert d.method == "model-free" and d.condition == "unbalance" and "outside the library" in d.tier_reason


def test_a_shaft_turning_the_other_way_is_mirrored_at_the_edge(paper_rig, bases):
    op = _op(offset_m=0.2e-3, angle_rad=4.4e-3, unbalance=0.5e-3, orientation_rad=math.radians(60))
    record = _record(paper_rig, op, seed=8)
    mirrored = dataclasses.replace(record, channels=tuple(
        dataclasses.replace(c, probe_angle_rad=-c.probe_angle_rad) if c.probe_angle_rad is not None else c
        for c in record.channels))
    d = diagnose(record, bases, coupling_stations=COUPLING)
    m = diagnose(mirrored, bases, machine=MachineContext(rotation="y_to_x", coupling_stations=COUPLING))
    assert m.condition == d.condition == "combined_misalignment"
    assert m.offset_m.estimate == pytest.approx(d.offset_m.estimate, rel=1e-6)
    assert math.remainder(m.direction_rad + d.direction_rad, 2 * math.pi) == pytest.approx(0.0, abs=1e-6)


def test_the_keyphasor_angle_is_machine_metadata(paper_rig, bases):
    """A keyphasor probe 70 deg round the casing marks the shaft 70 deg later: given as metadata, every phase,
    hence the direction and the unbalance, comes out as with a probe at the vertical."""
    op = _op(offset_m=0.2e-3, unbalance=1e-3, orientation_rad=math.radians(30))
    record = _record(paper_rig, op, seed=9, start_phase_rad=0.3)
    angle = math.radians(70)
    t = np.arange(record.n_samples) / record.sample_rate_hz
    phi = 0.3 + 2 * math.pi * SPEED_HZ * t - angle
    wrapped = (phi + math.pi) % (2 * math.pi) - math.pi
    pulse = np.clip(0.5 + np.minimum(wrapped, 0.19 - wrapped) / np.gradient(phi), 0, 1)
    moved = dataclasses.replace(record, channels=tuple(
        Channel(name=c.name, kind=c.kind, samples=pulse) if c.kind == "keyphasor" else c for c in record.channels))
    reference = diagnose(record, bases, coupling_stations=COUPLING)
    d = diagnose(moved, bases, machine=MachineContext(keyphasor_angle_rad=angle, coupling_stations=COUPLING))
    assert d.direction_rad == pytest.approx(reference.direction_rad, abs=math.radians(1))
    assert d.offset_m.estimate == pytest.approx(reference.offset_m.estimate, rel=1e-3)


def test_diagnosis_document(paper_rig, bases):
    d = diagnose(_record(paper_rig, CASES[4][1]), bases, coupling_stations=COUPLING, library={"rig": "paper"})
    doc = d.to_dict()
    assert doc["schema"] == DIAGNOSIS_SCHEMA
    for key in ("condition", "confidence", "probabilities", "method", "tier_reason", "speed_hz", "offset_m",
                "angle_rad", "direction_rad", "detection_limit", "severity", "evidence", "harmonics", "fit", "warnings",
                "library"):
        assert key in doc
    assert set(doc["probabilities"]) == {"healthy", "unbalance", "parallel_misalignment", "angular_misalignment",
                                         "combined_misalignment", "unknown"}
    assert doc["method"] == "model" and 0.7 <= doc["fit"]["explained_fraction"] <= 1.0
    assert doc["speed_hz"]["source"] == "keyphasor"
    assert doc["severity"]["zone"] in "ABCD"
    rules = {e["rule"] for e in doc["evidence"]}
    assert {"lateral_2x_1x", "torsional_odd_orders", "phase_across_coupling", "dominant_1x"} <= rules
    assert doc["harmonics"]["st4_theta"]["amplitude"][1] > 1e-6


def test_torsional_only_layout_sees_the_offset(paper_rig, bases):
    """Unbalance gives no torsion: the fit must not stumble on nuisances the layout cannot see."""
    layout = SensorLayout(torsional=(2, 4, 5, 7))
    record, _ = synthesize_record(paper_rig, _op(offset_m=0.2e-3, unbalance=1e-3), layout, sample_rate_hz=4000.0,
                                  duration_s=1.5, noise=NOISE, rng=np.random.default_rng(8))
    d = diagnose(record, bases)
    assert d.condition in ("parallel_misalignment", "combined_misalignment")
    assert d.offset_m.low <= 0.2e-3 <= d.offset_m.high


def test_a_single_probe_record_is_diagnosed(paper_rig, bases):
    layout = SensorLayout(probes=(ProbePair(4),))
    record, _ = synthesize_record(paper_rig, _op(angle_rad=6e-3, unbalance=1e-3), layout, sample_rate_hz=4000.0,
                                  duration_s=1.5, noise=NOISE, rng=np.random.default_rng(9))
    d = diagnose(record, bases, machine=_referenced(record))
    assert d.condition in ("angular_misalignment", "combined_misalignment")
    assert math.isfinite(d.detection_angle_rad)


def test_a_noise_free_record_keeps_finite_weights(paper_rig, bases):
    record, _ = synthesize_record(paper_rig, CASES[4][1], SensorLayout.full(paper_rig), sample_rate_hz=4000.0,
                                  duration_s=1.5, noise=NoiseSpec(), start_phase_rad=0.0)
    d = diagnose(record, bases)
    assert d.condition == "combined_misalignment"
    assert d.offset_m.estimate == pytest.approx(0.3e-3, rel=0.02)


def test_a_class_the_layout_cannot_see_lends_its_simpler_class_no_confidence(paper_rig, bases):
    """A lateral layout cannot see an offset at any plausible size: combined misalignment is reported as the
    angle it shows, with the angle class's own probability; the combined class's probability (the record cannot
    tell it from the angle alone) is counted as unknown, not as confidence in 'no offset'."""
    record = _record(paper_rig, _op(offset_m=0.3e-3, angle_rad=3e-3, unbalance=1e-3), layout="lateral")
    d = diagnose(record, bases, machine=_referenced(record))
    assert any("cannot see an offset" in w and "counted as unknown" in w for w in d.warnings)
    assert d.condition == "angular_misalignment"
    raw = d.fit.probabilities
    assert d.probabilities["combined_misalignment"] == 0.0
    assert d.probabilities["unknown"] == pytest.approx(raw["combined_misalignment"] + raw["parallel_misalignment"])
    assert sum(d.probabilities.values()) == pytest.approx(1.0)
    assert d.confidence == pytest.approx(raw["angular_misalignment"])
    assert 0.2 < d.confidence < 0.9  # the record shows an angle; whether there is an offset too it cannot say


@pytest.mark.parametrize("layout", ["full", "lateral"])
def test_intervals_cover_the_truth_on_perturbed_rigs(paper_rig, bases, layout):
    """Ten rigs whose bearing, coupling and drive constants are each off by up to 15 %: a damper 12 % stiffer
    scales the angle's centreline shift as a whole and leaves no residual (the inferred model error stays at its
    1 % floor), so only a stated rig magnitude uncertainty lets the 95 % intervals cover the truth."""
    from simulator.field import perturbed_rig

    op = _op(offset_m=0.2e-3, angle_rad=4.4e-3, unbalance=0.5e-3)
    covered = {"offset": 0, "angle": 0}
    for k in range(10):
        other, _ = perturbed_rig(paper_rig, np.random.default_rng(100 + k), spread=0.15, drive_spread=1.15)
        record = _record(other, op, layout=layout, seed=k)
        d = diagnose(record, bases, machine=_referenced(record))
        assert d.method == "model" and d.condition in ("angular_misalignment", "combined_misalignment")
        covered["offset"] += d.offset_m.low <= 0.2e-3 <= d.offset_m.high
        covered["angle"] += d.angle_rad.low <= 4.4e-3 <= d.angle_rad.high
    assert covered["angle"] >= 9 and covered["offset"] >= 9, covered


def test_a_class_below_its_detection_limit_is_suspected_not_handed_over(paper_rig, bases):
    """An angle of 0.05 mrad, about the detection limit: where the evidence favours the angle but its estimate
    is below the limit, the verdict falls back to the simpler class with that class's own probability (the
    angle's mass is not the fallback's), and a warning says the angle is suspected."""
    demoted = 0
    for seed in range(10):
        record = _record(paper_rig, _op(angle_rad=0.05e-3, unbalance=1e-3), seed=seed)
        d = diagnose(record, bases, machine=_referenced(record))
        if not any("angular_misalignment suspected, below the detection limit" in w for w in d.warnings):
            continue
        demoted += 1
        assert d.condition in ("healthy", "unbalance") and d.method == "model"
        assert d.probabilities == pytest.approx({**d.fit.probabilities, "unknown": 0.0})
        assert d.confidence == pytest.approx(d.fit.probabilities[d.condition])
        assert d.probabilities["angular_misalignment"] > d.confidence
        assert d.suspected == "angular_misalignment"
        assert d.to_dict()["suspected"] == {"condition": "angular_misalignment",
                                            "probability": d.probabilities["angular_misalignment"]}
    assert demoted >= 1
    clear = diagnose(_record(paper_rig, _op(angle_rad=2e-3, unbalance=1e-3), seed=0), bases,
                     machine=_referenced(record))
    assert clear.condition == "angular_misalignment" and clear.suspected is None
    assert clear.to_dict()["suspected"] is None


def _tacholess(rig, op, seed, probes=True):
    layout = SensorLayout(probes=SensorLayout.full(rig).probes if probes else (), torsional=(2, 4, 5, 7),
                          keyphasor=False)
    return synthesize_record(rig, op, layout, sample_rate_hz=4000.0, duration_s=1.5, noise=NOISE,
                             rng=np.random.default_rng(seed), known_speed=True, start_phase_rad=1.0 * seed)[0]


def test_without_keyphasor_an_offset_s_direction_is_known_modulo_pi(paper_rig, bases):
    """An offset's signature without a keyphasor: turning the direction by 180 deg and the start phase by 180 deg
    leaves its odd orders as they are, and the record has too little else to tell them apart: only the axis is
    reported, modulo 180 deg, with a warning."""
    orientation = math.radians(30)
    for seed in range(3):
        d = diagnose(_tacholess(paper_rig, _op(offset_m=0.2e-3, unbalance=1e-3, orientation_rad=orientation), seed),
                     bases, coupling_stations=COUPLING)
        assert d.condition == "parallel_misalignment"
        assert d.fit.fits[d.condition].mirror_delta_chi2 < 9.0
        assert d.direction_modulo_rad == pytest.approx(math.pi) and 0.0 <= d.direction_rad < math.pi
        assert d.to_dict()["direction_rad"]["modulo_rad"] == pytest.approx(math.pi)
        assert any("cannot be told from its opposite" in w for w in d.warnings)


def test_referenced_gaps_tell_an_angle_s_direction_from_its_opposite(paper_rig, bases):
    """The static shift against reference gaps flips with the direction and not with the start phase: the
    mirrored mode is thousands of chi-square away and the full direction comes back."""
    orientation = math.radians(30)
    record = _tacholess(paper_rig, _op(angle_rad=4.4e-3, unbalance=1e-3, orientation_rad=orientation), 1)
    d = diagnose(record, bases, machine=_referenced(record))
    assert d.condition == "angular_misalignment" and d.direction_modulo_rad == pytest.approx(2 * math.pi)
    assert abs(math.remainder(d.direction_rad - orientation, 2 * math.pi)) < math.radians(3)
    assert not any("cannot be told from its opposite" in w for w in d.warnings)


def test_a_static_model_error_does_not_widen_an_offset_the_torsion_measures(paper_rig, bases):
    """Unreferenced gaps on rigs 30 % off: the static shift is 100 % off (its inferred model error is at the
    bound), but the offset is read from the torsional odd orders, whose model error is a few %. Each
    group's model error widens a parameter by the share of it that group determines: the offset's interval
    stays a fraction of its size (it was +-200 %) and still covers the truth."""
    from simulator.field import perturbed_rig

    op = _op(offset_m=0.2e-3, angle_rad=4.4e-3, unbalance=0.5e-3)
    covered, widths = 0, []
    for k in range(6):
        other, _ = perturbed_rig(paper_rig, np.random.default_rng(100 + k))
        d = diagnose(_record(other, op, seed=k), bases, coupling_stations=COUPLING)
        assert d.method == "model" and d.condition in ("parallel_misalignment", "combined_misalignment")
        covered += d.offset_m.low <= 0.2e-3 <= d.offset_m.high
        widths.append((d.offset_m.high - d.offset_m.low) / (2 * d.offset_m.estimate))
    assert covered == 6 and float(np.median(widths)) < 0.8, widths


def test_a_weak_line_the_simpler_class_leaves_is_still_the_model_s_to_answer(paper_rig, bases):
    """A 1X of about three model-error floors (unbalance 0.4 g m, lab noise): the evidence cannot choose between
    healthy and unbalance, and healthy, the likeliest by a little, leaves that 1X unexplained. The model still
    explains the record (its unbalance fit does), so the model tier answers; judging adequacy by the likeliest
    fit alone handed such records to the rules with 'explains 0 %'."""
    lab = NoiseSpec(lateral_m=1e-9, torsional_rad=10e-9, gap_m=0.3e-6)
    answered = []
    for seed in range(4):
        record = _record(paper_rig, _op(unbalance=0.4e-3), layout="lateral", seed=seed, noise=lab)
        d = diagnose(record, bases, machine=_referenced(record))
        assert d.condition in ("healthy", "unbalance"), d.condition
        answered.append(d.method)
    assert answered == ["model"] * 4, answered


def test_a_direction_the_record_does_not_determine_is_not_reported(paper_rig, bases):
    """Torsional sensors alone without a keyphasor: turning the misalignment turns every torsional order's phase
    as a start phase would, so the direction is not in the record (its 95 % interval spans the half-turn). The
    offset is still measured; the direction is None, with a warning."""
    record = _tacholess(paper_rig, _op(offset_m=0.2e-3, unbalance=1e-3, orientation_rad=math.radians(30)), 0,
                        probes=False)
    d = diagnose(record, bases, coupling_stations=COUPLING)
    assert d.condition == "parallel_misalignment" and d.offset_m.low <= 0.2e-3 <= d.offset_m.high
    assert d.direction_rad is None and d.to_dict()["direction_rad"] is None
    assert any("direction is not determined" in w for w in d.warnings)


def test_an_unbalance_beyond_the_prior_bound_does_not_sink_its_classes(paper_rig, bases):
    """30 g m on each disc, three times `max_unbalance_kg_m`, with a 0.05 mm offset: the prior's bound on a
    nuisance is a normalisation, not a belief that larger unbalances cannot occur. Integrating the likelihood
    over a box that excludes the estimate cost the offset's fit a log evidence of 18000, and a 100 % model
    error 'angular' fit won, handed to the rules."""
    d = diagnose(_record(paper_rig, _op(offset_m=0.05e-3, unbalance=30e-3)), bases, coupling_stations=COUPLING)
    assert d.method == "model" and d.condition == "parallel_misalignment"
    assert d.offset_m.estimate == pytest.approx(0.05e-3, rel=0.1)


def test_a_probe_at_a_station_the_rig_lacks_is_left_out_of_the_fit_not_a_refusal(paper_rig, bases):
    """A record with one more probe pair at a station the rig file does not describe: the model tier fits
    the others, says which channels it left out, and answers as without them."""
    record = _record(paper_rig, _op(offset_m=0.2e-3, unbalance=1e-3))
    extra = tuple(dataclasses.replace(c, name=f"{c.name}_far", station=99) for c in record.channels
                  if c.kind.startswith("lateral"))[:2]
    widened = dataclasses.replace(record, channels=record.channels + extra)
    plain = diagnose(record, bases, machine=_referenced(record))
    d = diagnose(widened, bases, machine=_referenced(record))
    assert d.method == "model" and d.condition == plain.condition == "parallel_misalignment"
    assert d.offset_m.estimate == pytest.approx(plain.offset_m.estimate, rel=1e-6)
    assert any("left out of the model fit" in w and "(station 99)" in w for w in d.warnings)
    assert not any("left out of the model fit" in w for w in plain.warnings)
