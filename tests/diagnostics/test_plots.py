"""The engineer's plots read back what was put into a record: a whirl's circle, a centreline shift, a phase ramp."""

from __future__ import annotations

import math

import numpy as np
import pytest

from diagnostics.machine import MachineContext
from diagnostics.pipeline import diagnose
from diagnostics.plots import history_point, plot_data
from diagnostics.records import Channel, Record

FS, SPEED = 4000.0, 50.0
ANGLES = (math.radians(45.0), math.radians(135.0))


def _record(*, radius=30e-6, lag_rad=0.0, shift_xy=(0.0, 0.0), sense=1.0, second=0.0, n=8000):
    """Two probes at 45/135 deg reading a circular 1X whirl (x = r cos(phi - lag), y = sense r sin(phi - lag))
    about a static position ``shift_xy``, plus a keyphasor pulse as the mark passes x (phi = 0)."""
    t = np.arange(n) / FS
    phi = 2 * math.pi * SPEED * t
    x = radius * np.cos(phi - lag_rad) + second * np.cos(2 * phi) + shift_xy[0]
    y = sense * radius * np.sin(phi - lag_rad) + shift_xy[1]
    chans = [Channel(f"p{k}", "lateral_x" if k == 0 else "lateral_y", x * math.cos(a) + y * math.sin(a), station=4,
                     probe_angle_rad=a) for k, a in enumerate(ANGLES)]
    kp = np.where(np.mod(phi, 2 * math.pi) < 0.2, 5.0, 0.0)
    chans.append(Channel("kp", "keyphasor", kp))
    return Record(machine_id="m", sample_rate_hz=FS, channels=tuple(chans))


def _plots(record, machine=None):
    machine = machine or MachineContext(speed_range_hz=(40.0, 60.0))
    d = diagnose(record, None, machine=machine)
    return plot_data(record, d.speed, machine), d


@pytest.mark.parametrize(("sense", "rotation", "whirl"), [(1.0, "x_to_y", "forward"), (-1.0, "x_to_y", "reverse"),
                                                           (-1.0, "y_to_x", "forward")])
def test_a_circular_1x_whirl_draws_a_circle_of_its_radius_and_direction(sense, rotation, whirl):
    machine = MachineContext(speed_range_hz=(40.0, 60.0), rotation=rotation)
    plots, _ = _plots(_record(sense=sense), machine)
    (orbit,) = plots["orbit"]
    one = orbit["filtered"]["1X"]
    assert one["semi_major_m"] == pytest.approx(30e-6, rel=2e-3)
    assert one["semi_minor_m"] == pytest.approx(30e-6, rel=2e-3)  # a circle: both axes the radius
    assert one["sense"] == ("x_to_y" if sense > 0 else "y_to_x") and orbit["whirl"] == whirl
    radius = np.hypot(orbit["unfiltered"]["x_m"], orbit["unfiltered"]["y_m"])
    np.testing.assert_allclose(radius, 30e-6, rtol=2e-3)
    assert orbit["unfiltered"]["sense"] == one["sense"]
    assert orbit["filtered"]["2X"]["semi_major_m"] < 1e-3 * 30e-6
    assert len(orbit["keyphasor"]) >= 3  # the mark passes the keyphasor probe once per revolution
    for mark in orbit["keyphasor"]:  # at phi = 0 the whirl is on the +x axis
        assert (mark["x_m"], mark["y_m"]) == pytest.approx((30e-6, 0.0), abs=2e-6)


def test_a_known_dc_shift_moves_the_centreline_by_that_much():
    gaps = {"p0": 0.0, "p1": 0.0}
    machine = MachineContext(speed_range_hz=(40.0, 60.0), reference_gaps_m=gaps, clearances_m={4: 200e-6})
    base, _ = _plots(_record(), machine)
    moved, _ = _plots(_record(shift_xy=(40e-6, -25e-6)), machine)
    (a,), (b,) = base["centreline"], moved["centreline"]
    assert a["referenced"] and (a["x_m"], a["y_m"]) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert (b["x_m"] - a["x_m"], b["y_m"] - a["y_m"]) == pytest.approx((40e-6, -25e-6), abs=1e-9)
    assert b["clearance_m"] == 200e-6 and b["clearance_centre_m"] == {"x_m": 100e-6, "y_m": 0.0}
    unreferenced, _ = _plots(_record(shift_xy=(40e-6, 0.0)))
    assert not unreferenced["centreline"][0]["referenced"] and unreferenced["centreline"][0]["clearance_m"] is None


def test_a_phase_ramp_reads_back_on_the_polar_data():
    lags = np.radians([0.0, 30.0, 60.0, 90.0, 120.0])
    phases = []
    for lag in lags:
        _, d = _plots(_record(lag_rad=float(lag)))
        point = history_point(d.to_dict())
        assert point["phase_known"]
        phases.append(point["orders"]["p0"]["1X"]["phase_rad"])
    steps = np.angle(np.exp(1j * (np.array(phases) - phases[0])))
    np.testing.assert_allclose(steps, -np.angle(np.exp(1j * lags)), atol=math.radians(0.5))


def test_the_waveform_carries_every_channel_and_the_keyphasor_times():
    plots, _ = _plots(_record(second=5e-6))
    wave = plots["waveform"]
    assert [c["name"] for c in wave["channels"]] == ["p0", "p1", "kp"]
    assert len(wave["t_s"]) == len(wave["channels"][0]["samples"]) <= 4 * 128 + 2
    np.testing.assert_allclose(np.diff(wave["keyphasor_t_s"]), 1 / SPEED, rtol=1e-3)
    two = plots["orbit"][0]["filtered"]["2X"]  # 2X along x alone: a line (a flat ellipse) of 5 um amplitude
    assert two["semi_major_m"] == pytest.approx(5e-6, rel=0.01) and two["semi_minor_m"] < 0.05e-6
