"""Speed and shaft angle from real signals: keyphasor polarity, hysteresis and jitter; tacholess estimates inside
the machine's range, the harmonic ambiguity, mains pickup, and an uncertainty that matches the spread."""

from __future__ import annotations

import math

import numpy as np
import pytest

from diagnostics.config import DiagnosticsConfig
from diagnostics.errors import InsufficientDataError
from diagnostics.records import Channel, Record
from diagnostics.speed import keyphasor_events, shaft_angle

FS = 4000.0
T = np.arange(int(2 * FS)) / FS


def _pulse(phi, width=0.19, rise_samples=1.0):
    wrapped = (phi + math.pi) % (2 * math.pi) - math.pi
    step = np.gradient(phi) * rise_samples
    return np.clip(0.5 + np.minimum(wrapped, width - wrapped) / step, 0, 1)


def _record(signals, *, kind="lateral_x", keyphasor=None, speed_hz=None, fs=FS):
    channels = [Channel(name=f"c{k}", kind=kind, samples=s, station=3 + k) for k, s in enumerate(signals)]
    if keyphasor is not None:
        channels.append(Channel(name="kp", kind="keyphasor", samples=keyphasor))
    return Record(machine_id="t", sample_rate_hz=fs, channels=tuple(channels), speed_hz=speed_hz)


def test_a_notch_keyphasor_marks_the_same_shaft_angle_as_a_projection():
    """The leading edge of the short state is the mark: a negative-going notch no longer shifts order k by
    k x the notch width."""
    phi = 2 * math.pi * 45.0 * T + 0.7
    projection = shaft_angle(_record([np.zeros_like(T)], keyphasor=_pulse(phi)))
    notch = shaft_angle(_record([np.zeros_like(T)], keyphasor=3.0 - 2.0 * _pulse(phi)))
    assert notch.phase0_rad == pytest.approx(projection.phase0_rad, abs=1e-4)
    assert any("notch" in w for w in notch.warnings) and not projection.warnings
    assert np.allclose(np.cos(projection(T) - phi), 1.0, atol=1e-5)


def test_hysteresis_accepts_noisy_slow_edges(rng):
    """5 % noise on edges 8 samples long (16 kHz, a 10 % notch): every record is followed, the phase within the
    edges' jitter, and no edge triggers twice."""
    fs = 16000.0
    t = np.arange(int(2 * fs)) / fs
    phi = 2 * math.pi * 45.0 * t + 0.2
    for _ in range(10):
        kp = _pulse(phi, width=0.6, rise_samples=8.0) + 0.05 * rng.standard_normal(t.size)
        record = _record([np.zeros_like(t)], keyphasor=kp, fs=fs)
        angle = shaft_angle(record)
        assert angle.speed_hz == pytest.approx(45.0, rel=1e-4)
        assert abs(math.remainder(float(angle(t[:1])[0] - phi[0]), 2 * math.pi)) < 0.01
        times, polarity = keyphasor_events(kp, fs)
        assert polarity == "projection" and len(times) == 90


def test_keyphasor_jitter_is_measured_and_enters_the_phase_error(rng):
    """Edge jitter of 10 mrad of shaft angle: reported as the keyphasor's phase error (used in the fit)."""
    n_rev = 90
    jitter = rng.normal(0.0, 0.01, n_rev + 2)
    phi = 2 * math.pi * 45.0 * T
    rev = np.floor(phi / (2 * math.pi)).astype(int)
    angle = shaft_angle(_record([np.zeros_like(T)], keyphasor=_pulse(phi - jitter[rev])))
    assert 0.006 < angle.phase_error_rad < 0.015


def test_a_stated_speed_that_contradicts_the_keyphasor_is_warned_about():
    phi = 2 * math.pi * 45.0 * T
    angle = shaft_angle(_record([np.zeros_like(T)], keyphasor=_pulse(phi), speed_hz=46.0))
    assert angle.source == "keyphasor" and angle.speed_hz == pytest.approx(45.0, rel=1e-4)
    assert any("states 2760.0 rpm but the keyphasor gives 2700.0 rpm" in w for w in angle.warnings)


def test_even_orders_only_give_the_speed_not_twice_it(rng):
    """A lateral-only paper-model signature (2X, 4X, 6X): inside the machine's range the fundamental wins."""
    f = 48.0
    x = sum(a * np.cos(k * 2 * math.pi * f * T + k) for k, a in ((2, 1.0), (4, 0.6), (6, 0.3)))
    record = _record([x + 0.05 * rng.standard_normal(T.size)])
    angle = shaft_angle(record, speed_range_hz=(36.0, 66.0))
    assert angle.mean_speed_hz(record.duration_s) == pytest.approx(f, rel=1e-4)


def test_a_pure_1x_gives_the_speed_not_half_of_it(rng):
    """Unbalance alone: f/2, f/3 ... explain the same single line; the strongest 1X breaks the tie (30 trials)."""
    for _ in range(30):
        f = rng.uniform(42.0, 58.0)
        x = np.cos(2 * math.pi * f * T + rng.uniform(0, 6)) + 0.3 * rng.standard_normal(T.size)
        angle = shaft_angle(_record([x]), speed_range_hz=(20.0, 70.0))
        assert angle.mean_speed_hz(2.0) == pytest.approx(f, rel=1e-4)


def test_a_faint_1x_beside_even_orders_gives_the_fundamental_in_a_wide_range(rng):
    """2X, 4X, 6X at 48 Hz and a 1X of 5 % searched over 20-100 Hz: 48 Hz explains the 48 Hz line, 96 Hz
    cannot, though it explains nearly as much power and has the stronger 1X."""
    f = 48.0
    x = sum(a * np.cos(k * 2 * math.pi * f * T + k) for k, a in ((1, 0.05), (2, 1.0), (4, 0.6), (6, 0.3)))
    record = _record([x + 0.05 * rng.standard_normal(T.size)])
    assert shaft_angle(record, speed_range_hz=(20.0, 100.0)).mean_speed_hz(2.0) == pytest.approx(f, rel=1e-4)


def test_even_orders_alone_in_a_wide_range_are_a_machine_with_a_1x(rng):
    """Lines at 96, 192 and 288 Hz only, 20-100 Hz allowed: a machine at 48 Hz and one at 96 Hz explain the
    same lines, and residual unbalance always gives a 1X, so 96 Hz (the stated rule, pinned)."""
    x = sum(a * np.cos(k * 2 * math.pi * 48.0 * T + k) for k, a in ((2, 1.0), (4, 0.6), (6, 0.3)))
    record = _record([x + 0.05 * rng.standard_normal(T.size)])
    assert shaft_angle(record, speed_range_hz=(20.0, 100.0)).mean_speed_hz(2.0) == pytest.approx(96.0, rel=1e-4)


def _mains_comb(rng, amplitude):
    return sum(a * np.cos(2 * math.pi * 50.0 * h * T + rng.uniform(0, 6))
               for h, a in ((1, amplitude), (2, amplitude), (3, amplitude), (4, 0.05), (5, 0.05)))


def test_a_weak_1x_beside_a_strong_mains_comb_is_the_shaft(rng):
    """A healthy machine on 8 probes: a lone 1X of 40 times the noise energy per probe, under pickup 45 dB
    stronger at 50, 100 and 150 Hz (and faint at 200, 250 Hz). The comb explains more energy as a machine at
    50 Hz than the 1X does, and the skirt of its lines beyond their mask outscores the 1X in the spectrum: the
    1X is the shaft all the same (10 trials), within 3 stated uncertainties, and within 0.1 % unless the
    speed is said to rest on weak lines."""
    for _ in range(10):
        f = rng.uniform(40.5, 44.0)
        channels = [0.1 * np.cos(2 * math.pi * f * T + rng.uniform(0, 6)) + _mains_comb(rng, 3.0)
                    + rng.standard_normal(T.size) for _ in range(8)]
        angle = shaft_angle(_record(channels), speed_range_hz=(40.0, 60.0))
        error = abs(angle.mean_speed_hz(2.0) - f)
        assert error < 3 * angle.uncertainty_hz
        assert error < 1e-3 * f or any("weak lines" in w for w in angle.warnings)


def test_a_machine_on_the_mains_frequency_is_warned_and_uncertain_by_a_resolution(rng):
    """Orders 1-3 of a machine at exactly 50 Hz and no pickup: the speed, with the synchronous warning and an
    uncertainty of the resolution (1 / 2 s), since pickup there could not be told from it."""
    x = sum(a * np.cos(k * 2 * math.pi * 50.0 * T + 0.3 * k) for k, a in ((1, 1.0), (2, 0.5), (3, 0.2)))
    angle = shaft_angle(_record([x + 0.1 * rng.standard_normal(T.size)]), speed_range_hz=(40.0, 60.0))
    assert angle.mean_speed_hz(2.0) == pytest.approx(50.0, abs=0.01)
    assert angle.uncertainty_hz >= 0.5 and any("runs synchronously" in w for w in angle.warnings)
    stated = shaft_angle(_record([x + 0.1 * rng.standard_normal(T.size)], speed_hz=50.0))
    assert stated.source == "known" and not any("a keyphasor or a stated speed would tell" in w
                                                for w in stated.warnings)
    assert any("the stated speed is the mains frequency" in w for w in stated.warnings)


def test_a_machine_within_a_resolution_of_pickup_states_an_uncertainty_that_covers_it(rng):
    """A weak 1X at 50.27 Hz under stronger pickup at 50 Hz in a 2 s record (half a resolution apart): whether
    it is resolved or taken for the pickup, the truth lies within 3 stated uncertainties (8 trials)."""
    for _ in range(8):
        x = 0.2 * np.cos(2 * math.pi * 50.27 * T + rng.uniform(0, 6)) + _mains_comb(rng, 0.5)
        angle = shaft_angle(_record([x + 0.1 * rng.standard_normal(T.size)]), speed_range_hz=(40.0, 60.0))
        assert abs(angle.mean_speed_hz(2.0) - 50.27) < 3 * angle.uncertainty_hz


def test_a_clean_drifting_record_is_within_its_uncertainty(rng):
    """Noise 1e-5 of the 1X, a drift of 0.4 % over the record: the error within twice the stated uncertainty
    (the Cramer-Rao bound alone, some 1e-7 of the speed, is below what the whitening and the speed model hold
    to; the stated floor is not)."""
    f, duration = 47.3, 2.0
    shaft = 0.4 + 2 * math.pi * f * (T + 0.004 * (T**2 / (2 * duration) - T / 2))
    channels = [sum(a * np.cos(k * shaft + k) for k, a in ((1, 1.0), (2, 0.4), (3, 0.1)))
                + 1e-5 * rng.standard_normal(T.size) for _ in range(4)]
    angle = shaft_angle(_record(channels), speed_range_hz=(40.0, 60.0))
    assert abs(angle.mean_speed_hz(duration) - f) < 2 * angle.uncertainty_hz
    assert angle.uncertainty_hz < 1e-4 * f


def test_the_reported_uncertainty_matches_the_spread(rng):
    """The Cramer-Rao bound of a real sinusoid's frequency (24 sigma^2 / (A^2 (2 pi)^2 N T^2)) against 40 trials."""
    f = 43.21
    estimates, reported = [], []
    for _ in range(40):
        x = np.cos(2 * math.pi * f * T + rng.uniform(0, 6)) + 0.3 * np.cos(3 * 2 * math.pi * f * T + 1.0)
        y = 0.5 * np.cos(2 * math.pi * f * T + 2.0)
        record = _record([x + 0.5 * rng.standard_normal(T.size), y + 0.5 * rng.standard_normal(T.size)])
        angle = shaft_angle(record, speed_range_hz=(35.0, 55.0))
        estimates.append(angle.mean_speed_hz(2.0))
        reported.append(angle.uncertainty_hz)
    ratio = float(np.std(estimates)) / float(np.mean(reported))
    assert 0.7 < ratio < 1.4
    single = 24 * 0.5**2 / (1.0**2 * (2 * math.pi) ** 2 * T.size * 2.0**2)  # one sinusoid of amplitude 1
    assert np.mean(reported) < math.sqrt(single)  # three lines together know more than one


def test_a_mains_comb_is_not_taken_for_the_shaft(rng):
    """Strong pickup at 50 Hz and its harmonics, a weaker machine 1X and 2X at 43.7 Hz."""
    f = 43.7
    mains = sum(2.0 * np.cos(2 * math.pi * 50.0 * h * T + h) for h in (1, 2, 3))
    x = 0.5 * np.cos(2 * math.pi * f * T) + 0.2 * np.cos(4 * math.pi * f * T) + mains
    angle = shaft_angle(_record([x + 0.3 * rng.standard_normal(T.size)]), speed_range_hz=(40.0, 60.0))
    assert angle.mean_speed_hz(2.0) == pytest.approx(f, rel=1e-4)


def test_a_machine_next_to_the_mains_frequency_is_found(rng):
    """A 1X at 49.8 Hz beside a 50 Hz pickup of the same size, 0.2 Hz apart in a 2 s record: the masked
    spectrum cannot see it, the fit with the mains line as a nuisance can."""
    f = 49.8
    x = np.cos(2 * math.pi * f * T + 0.3) + np.cos(2 * math.pi * 50.0 * T + 1.0)
    angle = shaft_angle(_record([x + 0.1 * rng.standard_normal(T.size)]), speed_range_hz=(40.0, 60.0))
    assert angle.mean_speed_hz(2.0) == pytest.approx(f, rel=1e-3)


def test_lines_only_at_the_mains_frequency_are_a_synchronous_machine_or_pickup_and_say_so(rng):
    """A turbo-generator at 3000 rpm looks exactly like 50 Hz pickup: the speed is given, with a warning."""
    mains = sum(np.cos(2 * math.pi * 50.0 * h * T + h) for h in (1, 2, 3))
    angle = shaft_angle(_record([mains + 0.1 * rng.standard_normal(T.size)]), speed_range_hz=(40.0, 60.0))
    assert angle.speed_hz == pytest.approx(50.0, rel=1e-5)
    assert any("runs synchronously" in w for w in angle.warnings)


def test_the_search_stays_inside_the_range(rng):
    """A 4X-only record at 44 Hz (176 Hz line): in 40-60 Hz the answer is 44 Hz, never 176 or 58.7 Hz."""
    x = np.cos(4 * 2 * math.pi * 44.0 * T) + 0.1 * rng.standard_normal(T.size)
    angle = shaft_angle(_record([x]), speed_range_hz=(40.0, 60.0))
    assert 40.0 <= angle.speed_hz <= 60.0 and angle.mean_speed_hz(2.0) == pytest.approx(44.0, rel=1e-4)
    blind = shaft_angle(_record([x]))
    assert any("searched blind" in w for w in blind.warnings)


def test_a_stated_speed_is_refined_from_the_orders(rng):
    f = 47.3
    x = np.cos(2 * math.pi * f * T) + 0.5 * np.cos(2 * 2 * math.pi * f * T + 1) + 0.1 * rng.standard_normal(T.size)
    angle = shaft_angle(_record([x], speed_hz=f * 1.01))
    assert angle.source == "known" and angle.mean_speed_hz(2.0) == pytest.approx(f, rel=1e-5)
    assert any("was refined to" in w for w in angle.warnings)


def test_drift_is_followed_without_a_keyphasor(rng):
    f0, drift = 45.0, 0.1  # 0.2 Hz over the record: 0.44 %
    phi = 2 * math.pi * (f0 * T + 0.5 * drift * T**2)
    x = np.cos(phi) + 0.5 * np.cos(3 * phi + 1) + 0.2 * np.cos(5 * phi + 2) + 0.05 * rng.standard_normal(T.size)
    angle = shaft_angle(_record([x]), speed_range_hz=(40.0, 60.0))
    assert angle.drift_hz_s == pytest.approx(drift, abs=0.01)
    assert angle.mean_speed_hz(2.0) == pytest.approx(f0 + drift, rel=2e-5)


def test_no_line_at_all_is_a_clear_error(rng):
    with pytest.raises(InsufficientDataError, match="cannot estimate the shaft speed"):
        shaft_angle(_record([rng.standard_normal(T.size)]), DiagnosticsConfig(), speed_range_hz=(40.0, 60.0))


def test_a_mark_narrower_than_half_a_percent_of_a_revolution_is_found():
    """A 1° projection (0.3 % of a revolution) at 50 kHz: the 99.5th percentile is the baseline, the pulses
    are found all the same."""
    fs = 50000.0
    t = np.arange(int(2 * fs)) / fs
    phi = 2 * math.pi * 45.0 * t + 0.4
    angle = shaft_angle(_record([np.zeros_like(t)], keyphasor=_pulse(phi, width=math.radians(1.0)), fs=fs))
    assert angle.source == "keyphasor" and angle.speed_hz == pytest.approx(45.0, rel=1e-5)
    assert abs(math.remainder(float(angle(t[:1])[0] - phi[0]), 2 * math.pi)) < 0.02


def test_a_keyphasor_that_stops_mid_record_is_warned_and_its_phase_error_grows(rng):
    """Pulses over the first half only: the angle in the second half is extrapolated; the diagnosis says so
    and the phase error grows with the time past the last pulse."""
    phi = 2 * math.pi * 45.0 * T + 0.3
    jitter = 0.01 * rng.standard_normal(200)
    rev = np.floor(phi / (2 * math.pi)).astype(int)
    full = _pulse(phi - jitter[rev])
    half = full.copy()
    half[T > 1.0] = 0.0
    whole = shaft_angle(_record([np.zeros_like(T)], keyphasor=full))
    partial = shaft_angle(_record([np.zeros_like(T)], keyphasor=half))
    assert not any("cover only" in w for w in whole.warnings)
    assert any("cover only" in w and "extrapolated" in w for w in partial.warnings)
    assert partial.uncertainty_hz > 2.0 * whole.uncertainty_hz
    assert partial.phase_error_rad > 1.5 * whole.phase_error_rad  # a quadratic extrapolated over 1 s
