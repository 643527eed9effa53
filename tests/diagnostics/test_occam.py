"""The Occam factors against numerical quadrature of the same integral, and their bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from diagnostics.occam import log_box_factor, nuisance_log_factor


def _quadrature(g: float, c: float, h: float) -> float:
    value, _ = quad(lambda t: math.exp(-0.5 * g * (t - c) ** 2), -h, h, points=[min(max(c, -h), h)], limit=200)
    return math.log(value / (2 * h))


@pytest.mark.parametrize(("g", "c", "h"), [(1.0, 0.0, 1.0), (100.0, 0.3, 1.0), (1e4, -0.9, 1.0), (0.01, 0.5, 2.0),
                                           (50.0, 1.5, 1.0), (4.0, 3.0, 0.5)])
def test_the_box_factor_is_the_integral_over_the_prior(g, c, h):
    assert log_box_factor(np.array([g]), np.array([c]), h) == pytest.approx(_quadrature(g, c, h), rel=1e-6, abs=1e-9)


def test_the_box_factor_never_exceeds_one_and_is_one_for_an_unseen_direction():
    rng = np.random.default_rng(3)
    g, c = 10.0 ** rng.uniform(-4, 6, 200), rng.normal(0.0, 2.0, 200)
    assert all(log_box_factor(np.array([a]), np.array([b]), 1.0) <= 1e-12 for a, b in zip(g, c, strict=True))
    assert log_box_factor(np.zeros(3), np.ones(3), 0.5) == 0.0
    # independent directions add: the factor of two is the sum of the factors of each
    both = log_box_factor(np.array([3.0, 300.0]), np.array([0.1, -0.2]), 0.5)
    assert both == pytest.approx(log_box_factor(np.array([3.0]), np.array([0.1]), 0.5)
                                 + log_box_factor(np.array([300.0]), np.array([-0.2]), 0.5))


def test_a_well_determined_unbalance_beyond_the_bound_is_not_charged_the_likelihoods_tail():
    """An unbalance of 3x the prior bound, determined to 1 %: the widened box covers it, so its factor is
    the ordinary cost of a determined parameter (log of its spread over the box), not thousands."""
    bound = 10e-3
    sv = np.array([1.0 / (0.01 * 30e-3)])  # sigma = 1 % of 30 g m
    projections = sv * 30e-3
    factor = nuisance_log_factor(sv, projections, bound)
    assert -10.0 < factor < 0.0
    assert nuisance_log_factor(np.zeros(0), np.zeros(0), bound) == 0.0
