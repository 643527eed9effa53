"""Machine metadata: parsed in the units people write, validated with one error naming the field."""

from __future__ import annotations

import math

import pytest

from diagnostics.errors import RecordFormatError
from diagnostics.machine import MachineContext


def test_metadata_round_trips_in_its_own_units():
    doc = {"speed_range_rpm": [2400, 3600], "keyphasor_angle_deg": 45, "rotation": "y_to_x",
           "reference_gaps_um": {"st3_x": -12.5}, "reference_gap_uncertainty_um": 3.0, "coupling_stations": [4, 5]}
    machine = MachineContext.from_mapping(doc)
    assert machine.speed_range_hz == (40.0, 60.0)
    assert machine.keyphasor_angle_rad == pytest.approx(math.pi / 4)
    assert machine.mirrored and machine.reference_gaps_m == {"st3_x": pytest.approx(-12.5e-6)}
    again = MachineContext.from_mapping(machine.to_mapping())
    assert again.reference_gaps_m["st3_x"] == pytest.approx(machine.reference_gaps_m["st3_x"], rel=1e-12)
    assert again.rotation == machine.rotation
    assert again.speed_range_hz == pytest.approx(machine.speed_range_hz)
    assert again.coupling_stations == machine.coupling_stations


@pytest.mark.parametrize(("doc", "message"), [
    ({"speed_range_rpm": [3600, 2400]}, "0 < low < high"),
    ({"rotation": "clockwise"}, "rotation='clockwise' must be one of"),
    ({"reference_gaps_um": [1, 2]}, "must map channel names"),
    ({"keyphasor_angle": 3}, "unknown field"),
    ({"gap_uncertainty_um": -1}, "must be a finite number > 0"),
    ([], "must be a table"),
    ({"coupling_stations": [float("inf")]}, "machine metadata: cannot convert float infinity to integer"),
    ({"bearing_clearances_um": {float("inf"): 100}}, "machine metadata: cannot convert float infinity"),
])
def test_bad_metadata_is_one_clear_error(doc, message):
    with pytest.raises(RecordFormatError, match=message):
        MachineContext.from_mapping(doc)
