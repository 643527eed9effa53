"""Measurement points: records that name only their points, gap voltage, and what disagrees or is unknown."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest

from diagnostics.errors import RecordFormatError
from diagnostics.io import read
from diagnostics.machine import MachineContext
from diagnostics.mcap import write_mcap
from diagnostics.pipeline import diagnose
from diagnostics.points import MeasurementPoint, PointSet
from diagnostics.records import write_record
from simulator.config import Misalignment, OperatingPoint, Unbalance
from simulator.sensors import NoiseSpec, SensorLayout, synthesize_record

SENSITIVITY_V_PER_MM = 7.87
INSTALLATION_GAP_M = 1.2e-3


@pytest.fixture(scope="module")
def record(paper_rig):
    op = OperatingPoint(speed_hz=47.3, misalignment=Misalignment(offset_m=0.3e-3, angle_rad=2e-3),
                        unbalance=(Unbalance(station=2, kg_m=1e-3, phase_rad=0.4),))
    rec = synthesize_record(paper_rig, op, SensorLayout.full(paper_rig), sample_rate_hz=4000.0, duration_s=1.0,
                            noise=NoiseSpec(lateral_m=0.2e-6, torsional_rad=1e-6, gap_m=0.3e-6),
                            rng=np.random.default_rng(3))[0]
    return rec


def _point_doc(c, **extra):
    doc = {"name": c.name, "tags": [f"K101-{c.name.upper()}"], "kind": c.kind, "station": c.station}
    if c.probe_angle_rad is not None:
        doc["probe_angle_deg"] = math.degrees(c.probe_angle_rad)
    return {**doc, **extra}


def _machine(record, *, volts):
    """Points for every channel; lateral probes in metres (readings less the installation gap) or in gap volts."""
    points = []
    for c in record.channels:
        if not c.kind.startswith("lateral"):
            points.append(_point_doc(c, unit="V" if c.kind == "keyphasor" else "rad"))
        elif volts:
            points.append(_point_doc(c, sensitivity_v_per_mm=SENSITIVITY_V_PER_MM,
                                     reference_gap_v=-SENSITIVITY_V_PER_MM * 1e3 * INSTALLATION_GAP_M))
        else:
            points.append(_point_doc(c, unit="m", reference_gap_um=-INSTALLATION_GAP_M * 1e6))
    return MachineContext.from_mapping({"points": points, "coupling_stations": [4, 5],
                                        "speed_range_rpm": [2400, 3300]})


def _csv(record, *, header, scale):
    cols = [header(c) for c in record.channels]
    t = np.arange(record.n_samples) / record.sample_rate_hz
    table = np.column_stack([t] + [scale(c) for c in record.channels])
    buf = io.StringIO()
    np.savetxt(buf, table, delimiter=",", header="time_s," + ",".join(cols), comments="", fmt="%.17g")
    return buf.getvalue().encode()


def _reading_m(c):
    return c.samples - INSTALLATION_GAP_M if c.kind.startswith("lateral") else c.samples


def _volts(c):
    return _reading_m(c) * SENSITIVITY_V_PER_MM * 1e3 if c.kind.startswith("lateral") else c.samples


def _full_header(c):
    angle = "" if c.probe_angle_rad is None else f":{math.degrees(c.probe_angle_rad):.17g}"
    return f"{c.name}:{c.kind}:{'' if c.station is None else c.station}:{c.unit}{angle}"


def _close(a, b):
    assert a["offset_m"] == pytest.approx(b["offset_m"], rel=1e-9, abs=1e-15)
    assert a["probabilities"] == pytest.approx(b["probabilities"], rel=1e-9, abs=1e-12)
    for name, h in a["harmonics"].items():
        assert h["amplitude"] == pytest.approx(b["harmonics"][name]["amplitude"], rel=1e-9, abs=1e-15)
    assert [e["note"] for e in a["evidence"]] == [e["note"] for e in b["evidence"]]
    return True


def test_a_plain_plant_export_diagnoses_as_the_same_data_with_full_metadata(record):
    machine = _machine(record, volts=False)
    full = read(_csv(record, header=_full_header, scale=_reading_m))
    plain = read(_csv(record, header=lambda c: f"K101-{c.name.upper()}", scale=_reading_m), points=machine.points)
    assert [c.name for c in plain.channels] == [c.name for c in full.channels]
    assert not plain.warnings
    for a, b in zip(plain.channels, full.channels, strict=True):
        assert (a.kind, a.station) == (b.kind, b.station)
        assert a.probe_angle_rad == pytest.approx(b.probe_angle_rad) if b.probe_angle_rad is not None else True
        np.testing.assert_array_equal(a.samples, b.samples)
    with_gaps = MachineContext.from_mapping({**machine.to_mapping(), "points": []})
    _close(diagnose(plain, None, machine=machine).to_dict(), diagnose(full, None, machine=with_gaps).to_dict())


def test_a_record_in_gap_volts_diagnoses_as_the_record_in_metres(record):
    metres = read(_csv(record, header=lambda c: c.name, scale=_reading_m), points=_machine(record, volts=False).points)
    volts_machine = _machine(record, volts=True)
    volts = read(_csv(record, header=lambda c: c.name, scale=_volts), points=volts_machine.points)
    for a, b in zip(volts.channels, metres.channels, strict=True):
        np.testing.assert_allclose(a.samples, b.samples, rtol=1e-12, atol=1e-15)
    assert volts_machine.reference_gaps_m["st4_x"] == pytest.approx(-INSTALLATION_GAP_M, rel=1e-12)
    d_volts = diagnose(volts, None, machine=volts_machine)
    d_metres = diagnose(metres, None, machine=_machine(record, volts=False))
    _close(d_volts.to_dict(), d_metres.to_dict())


def test_unknown_columns_are_listed_and_not_used_and_disagreement_warns(record):
    machine = _machine(record, volts=False)
    names = [c.name for c in record.channels]
    cols = {names[0]: f"{names[0]}:lateral_y:9:m:45", "ch99": "ch99"}

    def header(c):
        return cols.get(c.name, c.name)

    data = _csv(record, header=header, scale=_reading_m).decode().splitlines()
    data[0] += ",ch99"
    data[1:] = [line + ",1.0" for line in data[1:]]
    rec = read("\n".join(data).encode(), points=machine.points)
    assert "ch99" not in [c.name for c in rec.channels] and len(rec.channels) == len(record.channels)
    assert any("'ch99'" in w and "not used" in w for w in rec.warnings)
    first = next(w for w in rec.warnings if names[0] in w)
    assert "kind lateral_y" in first and any("station 9" in w for w in rec.warnings)
    assert rec.channels[0].kind == record.channels[0].kind


def test_plain_columns_without_points_are_refused_with_the_reason(record):
    with pytest.raises(RecordFormatError, match="measurement point"):
        read(_csv(record, header=lambda c: c.name, scale=_reading_m))


def test_json_and_npz_channels_may_name_only_their_point(record, tmp_path):
    machine = _machine(record, volts=True)
    doc = {"machine_id": "k101", "sample_rate_hz": record.sample_rate_hz,
           "channels": [{"point": f"K101-{c.name.upper()}", "samples": _volts(c).tolist()} for c in record.channels]
           + [{"point": "spare", "samples": [0.0] * record.n_samples}]}
    rec = read(json.dumps(doc).encode(), points=machine.points)
    assert [c.name for c in rec.channels] == [c.name for c in record.channels]
    np.testing.assert_allclose(rec.channels[0].samples, _reading_m(record.channels[0]), rtol=1e-12)
    assert any("'spare'" in w for w in rec.warnings)
    header = {**doc, "channels": [{"point": c["point"]} for c in doc["channels"]]}
    arrays = {f"samples_{k}": np.array(c["samples"]) for k, c in enumerate(doc["channels"])}
    np.savez(tmp_path / "r.npz", record_json=np.array(json.dumps(header)), **arrays)
    again = read(tmp_path / "r.npz", points=machine.points)
    for a, b in zip(again.channels, rec.channels, strict=True):
        np.testing.assert_array_equal(a.samples, b.samples)
    written = tmp_path / "si.npz"
    write_record(rec, written)  # an SI record read with volt points: the unit disagrees, and it says so
    assert any("unit m, the point V" in w for w in read(written, points=machine.points).warnings)


def test_mcap_topics_map_to_points_by_pattern(record, tmp_path):
    path = tmp_path / "r.mcap"
    write_mcap([record], path)
    lateral = [c for c in record.channels if c.kind.startswith("lateral")][:2]
    points = PointSet(tuple(
        MeasurementPoint(name=f"P{k}", kind=c.kind, station=c.station, probe_angle_rad=c.probe_angle_rad, unit="m",
                         topics=(f"/*/st{c.station}/{c.kind[-1]}",)) for k, c in enumerate(lateral)))
    rec = read(path, points=points)
    assert [c.name for c in rec.channels] == ["P0", "P1"]
    np.testing.assert_allclose(rec.channels[0].samples, lateral[0].samples)
    assert any("MCAP topic" in w and "not used" in w for w in rec.warnings)
    assert not any("blocks say unit" in w for w in rec.warnings)
    volts = PointSet((MeasurementPoint(name="P0", kind=lateral[0].kind, station=lateral[0].station,
                                       probe_angle_rad=lateral[0].probe_angle_rad, sensitivity=7870.0,
                                       topics=(f"/*/st{lateral[0].station}/x",)),))
    rec = read(path, points=volts)  # blocks in metres read by a point in volts: said, and read as volts
    assert any("blocks say unit m, the point V" in w for w in rec.warnings)
    np.testing.assert_allclose(rec.channels[0].samples, lateral[0].samples / 7870.0)


@pytest.mark.parametrize(("doc", "message"), [
    ({"points": [{"name": "a", "kind": "lateral_x", "unit": "V"}]}, "needs a sensitivity"),
    ({"points": [{"name": "a", "kind": "lateral_x", "unit": "um", "sensitivity_v_per_mm": 7.87}]}, "not both"),
    ({"points": [{"name": "a", "kind": "lateral_x", "reference_gap_v": -9}]}, "needs the point's sensitivity"),
    ({"points": [{"name": "a", "kind": "radial"}]}, "kind='radial'"),
    ({"points": [{"name": "a", "kind": "lateral_x", "gain": 3}]}, "unknown field"),
    ({"points": [{"name": "a", "kind": "lateral_x"}, {"name": "b", "kind": "lateral_y", "tags": ["a"]}]},
     "both known as 'a'"),
    ({"points": {"name": "a"}}, "must be a list"),
    ({"bearing_clearances_um": {"4": -1}}, "must be a finite number > 0"),
])
def test_bad_points_are_one_clear_error(doc, message):
    with pytest.raises(RecordFormatError, match=message):
        MachineContext.from_mapping(doc)


def test_points_round_trip_in_their_own_units():
    doc = {"points": [{"name": "de_x", "tags": ["K101-DE-X"], "kind": "lateral_x", "station": 4,
                       "probe_angle_deg": 45.0, "sensitivity_mv_per_mil": 200.0, "reference_gap_v": -9.5,
                       "topics": ["/daq/ch1"]}], "bearing_clearances_um": {"4": 150.0}}
    machine = MachineContext.from_mapping(doc)
    point = machine.points.points[0]
    assert point.sensitivity == pytest.approx(7874.0157, rel=1e-6)
    assert machine.reference_gaps_m["de_x"] == pytest.approx(-9.5 / point.sensitivity)
    again = MachineContext.from_mapping(machine.to_mapping())
    p2 = again.points.points[0]
    assert (p2.name, p2.tags, p2.topics, p2.station) == (point.name, point.tags, point.topics, point.station)
    assert p2.sensitivity == pytest.approx(point.sensitivity) and p2.reference_gap_m == pytest.approx(
        point.reference_gap_m)
    assert again.clearances_m == {4: pytest.approx(150e-6)}
