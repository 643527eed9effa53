"""fit.py on synthetic bases with known answers: parameters, direction and start phase recovered within their
reported spread, the evidence picks the truth, the model error is inferred, and fit quality says what it sees."""

from __future__ import annotations

import math

import numpy as np
import pytest

from diagnostics.bases import (
    BASIS_ANGLE_ONLY,
    BASIS_ANGLE_WITH_OFFSET,
    BASIS_OFFSET,
    MISALIGNMENT_KINDS,
    MISALIGNMENT_ORIENTATIONS_DEG,
    Bases,
    misalignment_basis,
    unbalance_basis,
)
from diagnostics.directions import SensorRow, directional_basis
from diagnostics.fit import fit_conditions
from diagnostics.orders import OrderSpectrum
from diagnostics.signatures import ChannelKey

STATIONS = ((1, "shaft"), (2, "hub"), (3, "shaft"))
SIGMA = 1e-9


@pytest.fixture(scope="module")
def bases():
    """Random complex bases of plausible shape: misalignment at every order (static part real), unbalance at 1X."""
    rng = np.random.default_rng(5)
    keys = tuple(ChannelKey(s, b, sig) for s, b in STATIONS for sig in ("x", "y", "theta"))  # type: ignore[arg-type]
    names, values = [], []
    for deg in MISALIGNMENT_ORIENTATIONS_DEG:
        for kind in MISALIGNMENT_KINDS:
            v = (rng.normal(size=(len(keys), 9)) + 1j * rng.normal(size=(len(keys), 9))) * 1e-2
            v[:, 0] = v[:, 0].real
            v[2::3, 0] = 0.0  # no static torsion
            names.append(misalignment_basis(kind, deg))
            values.append(v)
    for station in (1, 3):
        v = np.zeros((len(keys), 9), dtype=complex)
        v[:, 1] = (rng.normal(size=len(keys)) + 1j * rng.normal(size=len(keys))) * 1e-3
        v[2::3, 1] = 0.0
        names.append(unbalance_basis(station))
        values.append(v)
    return Bases(speed_hz=50.0, channels=keys, orders=tuple(range(9)), names=tuple(names), values=np.array(values))


def _spectra(bases, *, offset=0.0, angle=0.0, psi=0.0, tau=0.0, unbalance=(0.0, 0.0), rng=None, scale_error=0.0):
    """Order spectra of XY probes at every station and a torsional sensor at the hub, from the model."""
    rng = rng or np.random.default_rng(0)
    keys = list(bases.channels)
    kind = BASIS_ANGLE_WITH_OFFSET if offset else BASIS_ANGLE_ONLY
    out = []
    for station, body in STATIONS:
        x = keys.index(ChannelKey(station, body, "x"))  # type: ignore[arg-type]
        sensors = [("x", "lateral_x", 0.0), ("y", "lateral_y", math.pi / 2)]
        if body == "hub":
            sensors.append(("theta", "torsional", 0.0))
        for suffix, sensor, alpha in sensors:
            rows = [SensorRow(order=k, torsional=sensor == "torsional", theta_row=x + 2, x_row=x, y_row=x + 1,
                              probe_angle_rad=alpha) for k in range(9)]
            c = offset * directional_basis(bases.orientations(BASIS_OFFSET), rows).at(psi)[0]
            c = c + angle * directional_basis(bases.orientations(kind), rows).at(psi)[0]
            c = c * np.exp(1j * np.arange(9) * tau)
            for u, station_u in zip(unbalance, (1, 3), strict=True):
                b = bases.get(unbalance_basis(station_u))
                c = c + u * (b[x + 2] if sensor == "torsional" else math.cos(alpha) * b[x] + math.sin(alpha) * b[x + 1])
            c = c * (1 + scale_error * rng.standard_normal(9))
            noise = SIGMA * (rng.standard_normal(9) + 1j * rng.standard_normal(9))
            noise[0] = SIGMA * rng.standard_normal()
            if sensor == "torsional":
                c[0], noise[0] = 0.0, 0.0
            out.append(OrderSpectrum(channel=f"st{station}_{suffix}", kind=sensor, station=station,
                                     probe_angle_rad=alpha, orders=tuple(range(9)), coefficients=c + noise,
                                     sigma=np.full(9, SIGMA), pk_pk=0.0))
    return out


def _config():
    from diagnostics.config import DiagnosticsConfig

    return DiagnosticsConfig(floor_lateral_m=0.0, floor_torsional_rad=0.0, gap_uncertainty_m=1e-9,
                             rig_scale_uncertainty=0.0)  # the bases are the truth here: the pulls test the statistics


@pytest.mark.parametrize("phase_known", [True, False])
def test_parameters_direction_and_start_phase_come_back_within_their_spread(bases, phase_known):
    truth = {"offset": 2e-6, "angle": 3e-6, "psi": 2.2, "tau": 0.0 if phase_known else 1.3,
             "unbalance": (1e-5, -2e-5j)}
    pulls = []
    for seed in range(4):
        result = fit_conditions(_spectra(bases, rng=np.random.default_rng(seed), **truth), bases,
                                phase_known=phase_known, config=_config())
        assert result.best == "combined_misalignment"
        assert result.probabilities["combined_misalignment"] > 0.99
        fit = result.fits["combined_misalignment"]
        sign = 1.0 if abs(math.remainder(fit.direction_rad - truth["psi"], 2 * math.pi)) < 1.0 else -1.0
        pulls += [(sign * fit.offset_m - truth["offset"]) / fit.offset_sigma_m,
                  (sign * fit.angle_rad - truth["angle"]) / fit.angle_sigma_rad]
        assert abs(math.remainder(fit.direction_rad - truth["psi"], math.pi)) < 4 * fit.direction_sigma_rad
        if not phase_known:
            assert abs(math.remainder(fit.start_phase_rad - truth["tau"], 2 * math.pi)) < 0.05
    assert np.max(np.abs(pulls)) < 4.0


@pytest.mark.parametrize(("condition", "truth"), [
    ("healthy", {}),
    ("unbalance", {"unbalance": (2e-5, 1e-5)}),
    ("parallel_misalignment", {"offset": 1e-6, "psi": 0.4, "unbalance": (2e-5, 0.0)}),
    ("angular_misalignment", {"angle": 1e-6, "psi": 2.9, "unbalance": (0.0, 1e-5)}),
])
def test_the_evidence_picks_the_condition_that_made_the_record(bases, condition, truth):
    result = fit_conditions(_spectra(bases, **truth), bases, phase_known=True, config=_config())
    assert result.best == condition
    assert result.explained_fraction > 0.95


def test_a_30_percent_model_error_is_inferred_and_a_missing_line_is_not_excused(bases):
    spectra = _spectra(bases, offset=2e-6, psi=1.0, unbalance=(1e-5, 0.0), scale_error=0.3)
    result = fit_conditions(spectra, bases, phase_known=True, config=_config())
    fit = result.fits[result.best]
    assert 0.12 < fit.model_error < 0.6
    assert result.p_value < 1e-6  # at the trusted 1 % it does not fit...
    assert result.explained_fraction > 0.8  # ...yet the model explains most of the record
    clean = fit_conditions(_spectra(bases, offset=2e-6, psi=1.0, unbalance=(1e-5, 0.0)), bases, phase_known=True,
                           config=_config())
    assert clean.fits[clean.best].model_error == pytest.approx(0.01)
    stray = _spectra(bases, offset=2e-6, psi=1.0, unbalance=(1e-5, 0.0))
    stray[0].coefficients[5] += 1e-4  # a line no basis has
    assert fit_conditions(stray, bases, phase_known=True, config=_config()).explained_fraction < 0.5


def test_the_detection_limit_scales_with_the_noise(bases):
    quiet = fit_conditions(_spectra(bases), bases, phase_known=True, config=_config())
    loud = [s.__class__(**{**s.__dict__, "sigma": 3 * s.sigma}) for s in _spectra(bases)]
    noisy = fit_conditions(loud, bases, phase_known=True, config=_config())
    assert noisy.detection_offset_m == pytest.approx(3 * quiet.detection_offset_m, rel=0.05)
    assert quiet.detection_offset_at_fit_m <= quiet.detection_offset_m


def _scaled(bases, *, unbalance=1.0, misalignment=1.0):
    """The bases with the unbalance and the misalignment columns scaled: a layout that barely sees one."""
    factor = np.array([unbalance if n.startswith("unbalance_") else misalignment for n in bases.names])
    return Bases(speed_hz=bases.speed_hz, channels=bases.channels, orders=bases.orders, names=bases.names,
                 values=bases.values * factor[:, None, None])


@pytest.mark.parametrize(("unbalance", "misalignment"), [(1e-5, 1.0), (1.0, 1e-6), (1e-5, 1e-6)])
def test_pure_noise_is_no_class_the_layout_barely_sees(bases, unbalance, misalignment):
    """Pure noise against columns that a prior-sized parameter moves by a fraction of the noise: the evidence
    (Occam factor at most the prior volume) cannot favour those classes; healthy keeps at least its share."""
    weak = _scaled(bases, unbalance=unbalance, misalignment=misalignment)
    for seed in range(4):
        result = fit_conditions(_spectra(weak, rng=np.random.default_rng(seed)), weak, phase_known=True,
                                config=_config())
        others = {c: p for c, p in result.probabilities.items() if c != "healthy"}
        assert max(others.values()) < 0.8, result.probabilities
        assert result.probabilities["healthy"] >= 0.5 * max(others.values()), result.probabilities
        assert all(math.isfinite(f.log_evidence) for f in result.fits.values())


def test_a_parameter_the_layout_cannot_see_costs_nothing(bases):
    """Columns of exactly zero (a singular Gram matrix): the Occam factor is 1, not 0 (log -inf)."""
    blind = _scaled(bases, misalignment=0.0)
    result = fit_conditions(_spectra(blind, unbalance=(2e-5, 1e-5)), blind, phase_known=True, config=_config())
    z = {c: f.log_evidence for c, f in result.fits.items()}
    assert all(math.isfinite(v) for v in z.values()), z
    assert z["parallel_misalignment"] == pytest.approx(z["unbalance"], abs=1e-6)


FLOOR = 50e-9  # the model-error floor of a lateral line in these tests (20 x the noise)


def test_an_unexplained_line_above_the_floors_is_counted_against_the_fit(bases):
    """A healthy record plus one stray lateral 5X of 10 floors: the only signal is a line no model makes, so the
    fit explains about none of it. Counting each whitened residual as unit noise when the floors make noise
    1/20 of a unit would subtract the record's whole row count and call it 'no signal' (explained 1.0)."""
    from diagnostics.config import DiagnosticsConfig

    config = DiagnosticsConfig(floor_lateral_m=FLOOR, floor_torsional_rad=FLOOR, gap_uncertainty_m=1e-9)
    spectra = _spectra(bases, rng=np.random.default_rng(3))
    spectra[0].coefficients[5] += 10 * FLOOR
    result = fit_conditions(spectra, bases, phase_known=True, config=config)
    assert result.explained_fraction_strict < 0.2
    assert result.explained_fraction < 0.2


@pytest.mark.parametrize(("stray_floors", "fits"), [(0.5, True), (3.0, False)])
def test_the_p_value_forgives_the_floor_and_no_more(bases, stray_floors, fits):
    """A stray line inside the model-error floor is no evidence against the model (p not small); one of 3 floors
    is 2 floors = 40 noise sigma beyond it (p tiny). Whitening by the floor-inflated sigma would give a
    chi-square of about 9 over some hundred degrees of freedom: p = 1 for both."""
    from diagnostics.config import DiagnosticsConfig

    config = DiagnosticsConfig(floor_lateral_m=FLOOR, floor_torsional_rad=FLOOR, gap_uncertainty_m=1e-9)
    spectra = _spectra(bases, unbalance=(2e-3, 1e-3), rng=np.random.default_rng(4))
    spectra[0].coefficients[5] += stray_floors * FLOOR
    result = fit_conditions(spectra, bases, phase_known=True, config=config)
    assert result.best == "unbalance"
    assert (result.p_value > 0.01) if fits else (result.p_value < 1e-6)


def test_the_rig_scale_uncertainty_widens_the_spreads_in_quadrature(bases):
    from diagnostics.config import DiagnosticsConfig

    spectra = _spectra(bases, offset=2e-6, angle=3e-6, psi=1.0, unbalance=(1e-5, 0.0))
    exact = fit_conditions(spectra, bases, phase_known=True, config=_config()).fits["combined_misalignment"]
    config = DiagnosticsConfig(**{**_config().__dict__, "rig_scale_uncertainty": 0.2})
    scaled = fit_conditions(spectra, bases, phase_known=True, config=config).fits["combined_misalignment"]
    systematic = math.hypot(exact.model_error, 0.2) ** 2 - exact.model_error**2
    assert scaled.offset_sigma_m**2 == pytest.approx(exact.offset_sigma_m**2 + systematic * exact.offset_m**2, rel=1e-6)
    assert scaled.angle_sigma_rad**2 == pytest.approx(exact.angle_sigma_rad**2 + systematic * exact.angle_rad**2,
                                                      rel=1e-6)


def test_pure_noise_is_no_signal_to_explain(bases):
    """Without floors the noise energy of ~120 real components fluctuates by sqrt(2 x 120) = 15: a fixed 'no
    signal' threshold of 25 took one pure-noise record in twenty for signal that the healthy fit leaves wholly
    unexplained (explained 0, the model tier handing over). Signal counts above 5 sigma of that fluctuation."""
    fractions = [fit_conditions(_spectra(bases, rng=np.random.default_rng(seed)), bases, phase_known=True,
                                config=_config()).explained_fraction for seed in range(40)]
    assert min(fractions) == 1.0, sorted(fractions)[:3]
