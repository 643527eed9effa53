"""Field records: what they are made of, and that the diagnosis reads them right (the out-of-model check)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from diagnostics.io import read
from diagnostics.machine import MachineContext
from diagnostics.pipeline import diagnose
from diagnostics.speed import keyphasor_events
from simulator.evalset import EvalSetSpec, generate_evaluation_set
from simulator.field import FieldRealism, field_record, perturbed_rig
from simulator.sensors import SensorLayout
from simulator.sweep import Grid, build_library

REALISM = FieldRealism(steps_per_rev=256, dead_channel_probability=0.0)
RANGE = (45.0, 50.0)


@pytest.fixture(scope="module")
def bases(paper_rig):
    library, _ = build_library(paper_rig, Grid(speed_hz=RANGE), workers=1, basis_step_hz=0.5)
    return library.bases()


def _machine(truth):
    meta = truth.machine
    low, high = meta["speed_range_rpm"]
    return MachineContext(speed_range_hz=(low / 60, high / 60), keyphasor_angle_rad=math.radians(
        meta["keyphasor_angle_deg"]), rotation=meta["rotation"], coupling_stations=tuple(meta["coupling_stations"]))


def test_a_perturbed_rig_stays_within_its_spread_and_valid(paper_rig):
    rig, factors = perturbed_rig(paper_rig, np.random.default_rng(1), spread=0.3, drive_spread=2.0)
    assert rig.config_hash() != paper_rig.config_hash()
    spread = [v for k, v in factors.items() if not k.startswith("drive")]
    assert len(spread) == 4 * 8 + 4 + 6 and all(0.7 <= v <= 1.3 for v in spread)
    assert all(0.5 <= factors[f"drive.{k}"] <= 2.0 for k in ("stiffness_nm_rad", "damping_nm_s_rad"))


def test_a_gear_field_record_comes_from_the_reference_path_with_field_sensors(paper_rig):
    rng = np.random.default_rng(2)
    record, truth = field_record(paper_rig, SensorLayout.full(paper_rig), rng=rng, condition="parallel_misalignment",
                                 family="gear", offset_m=0.2e-3, angle_rad=0.0, unbalance_kg_m=1e-3, speed_hz=47.0,
                                 speed_range_hz=RANGE, realism=REALISM, duration_s=1.5, reference_gaps=True)
    assert "reference path" in record.provenance[0] and truth.stable
    assert truth.machine["rotation"] in ("x_to_y", "y_to_x")
    assert set(truth.machine["reference_gaps_um"]) == {c.name for c in record.channels if c.kind.startswith("lateral")}
    times, polarity = keyphasor_events(record.channel("keyphasor").samples, record.sample_rate_hz)
    assert polarity in ("projection", "notch") and len(times) == pytest.approx(47.0 * 1.5, abs=2)
    probe = record.channel("st4_x")
    assert abs(np.mean(probe.samples)) < 0.2e-3  # a gap error of tens of micrometres, not a raw gap


def test_a_flexible_coupling_record_has_a_dominant_2x_and_no_torsional_signature(paper_rig):
    rng = np.random.default_rng(3)
    realism = FieldRealism(steps_per_rev=256, dead_channel_probability=0.0, noises=(REALISM.noises[0],))
    record, truth = field_record(paper_rig, SensorLayout.full(paper_rig), rng=rng, condition="parallel_misalignment",
                                 family="flexible", offset_m=0.0, angle_rad=0.0, unbalance_kg_m=1e-3, speed_hz=47.0,
                                 speed_range_hz=RANGE, realism=realism, duration_s=1.5)
    assert 0.6 <= truth.flexible_2x_1x <= 4.0
    t = np.arange(record.n_samples) / record.sample_rate_hz
    theta = record.channel("st4_theta").samples
    odd = abs(np.mean(theta * np.exp(-2j * math.pi * 47.0 * t)))
    assert odd < 1e-6 * 1e-2  # nanoradians at most: no gear-mesh torque


@pytest.mark.parametrize(("family", "condition", "offset_m", "angle_rad", "seed"), [
    ("gear", "unbalance", 0.0, 0.0, 11),
    ("gear", "parallel_misalignment", 0.25e-3, 0.0, 12),
    ("flexible", "parallel_misalignment", 0.0, 0.0, 13),
])
def test_field_records_are_diagnosed_right(paper_rig, bases, family, condition, offset_m, angle_rad, seed):
    """Records the diagnostics did not make (perturbed rig, reference path, any direction, field sensors,
    jittery keyphasor at a known angle, either rotation) come out right."""
    rng = np.random.default_rng(seed)
    record, truth = field_record(paper_rig, SensorLayout.full(paper_rig), rng=rng, condition=condition, family=family,
                                 offset_m=offset_m, angle_rad=angle_rad, unbalance_kg_m=1e-3, speed_hz=47.5,
                                 speed_range_hz=RANGE, realism=REALISM, duration_s=1.5)
    d = diagnose(record, bases, machine=_machine(truth))
    if condition == "unbalance":
        assert d.condition in ("healthy", "unbalance")
    elif family == "flexible":
        assert d.condition in ("parallel_misalignment", "angular_misalignment", "combined_misalignment")
    else:
        assert d.condition == condition and d.method == "model"
        assert d.offset_m.low <= offset_m <= d.offset_m.high
        assert abs(math.remainder(d.direction_rad - truth.direction_rad, 2 * math.pi)) < math.radians(20)


def test_a_field_evaluation_set_writes_records_and_their_machines(paper_rig, tmp_path):
    spec = EvalSetSpec(n_records=3, seed=4, realism="field", speed_hz=RANGE, duration_s=1.0, field=REALISM)
    out = generate_evaluation_set(paper_rig, spec, tmp_path)
    lines = [json.loads(line) for line in (out / "truth.jsonl").read_text().splitlines()]
    assert len(lines) == 3 and all(line["realism"] == "field" and "machine" in line for line in lines)
    for line in lines:
        record = read(out / line["file"])
        assert record.duration_s == pytest.approx(1.0)
        assert ("keyphasor" in [c.kind for c in record.channels]) == line["keyphasor"]


def test_the_registration_is_not_the_truth(paper_rig):
    """The machine metadata a field record comes with is an operator's: a wider operating range than the
    speeds drawn, a keyphasor angle off by a few degrees, a reference gap stated to 2 µm whatever it holds to."""
    realism = FieldRealism(steps_per_rev=128, dead_channel_probability=0.0, keyphasor_angle_error_rad=0.05,
                           speed_range_margin=0.1, reference_gap_error_m=(20e-6, 20e-6))
    record, truth = field_record(paper_rig, SensorLayout.lateral_only(paper_rig), rng=np.random.default_rng(5),
                                 condition="healthy", family="gear", offset_m=0.0, angle_rad=0.0,
                                 unbalance_kg_m=1e-3, speed_hz=47.0, speed_range_hz=RANGE, realism=realism,
                                 duration_s=0.5, reference_gaps=True)
    low, high = truth.machine["speed_range_rpm"]
    assert RANGE[0] * 54 <= low <= RANGE[0] * 60 and RANGE[1] * 60 <= high <= RANGE[1] * 66
    assert (low, high) != (RANGE[0] * 60, RANGE[1] * 60)
    assert truth.machine["reference_gap_uncertainty_um"] == pytest.approx(2.0)
    errors = [truth.machine["reference_gaps_um"][c.name] * 1e-6 - float(np.mean(c.samples))
              for c in record.channels if c.kind.startswith("lateral")]
    assert np.sqrt(np.mean(np.square(errors))) > 5e-6  # the stated 2 µm is optimistic for this machine
