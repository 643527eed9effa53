"""Occam factors of the evidence: the exact integral of a Gaussian likelihood over a uniform prior box.

A linear parameter with chi-square curvature g, unconstrained estimate c and a uniform prior on [-h, h] has
the factor (1 / 2h) int exp(-g (t - c)^2 / 2) dt relative to the likelihood at c: never above 1, and 1 for a
direction the data do not constrain, where the Laplace form sqrt(2 pi / g) / 2h would be unbounded (a review
found pure noise called `unbalance` 1.00 through it).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import log_ndtr

__all__ = ["log_box_factor", "nuisance_log_factor"]


def log_box_factor(curvature: np.ndarray, estimate: np.ndarray, half_width: np.ndarray | float) -> float:
    """Sum over independent directions of log (1 / 2h) int_{-h}^{h} exp(-g (t - c)^2 / 2) dt: the exact Occam
    factor of a linear parameter (curvature g of the chi-square, unconstrained estimate c) under a uniform
    prior on [-h, h], relative to the likelihood at c. Never above 0 (the posterior cannot be wider than the
    prior) and 0 for a direction the data do not constrain (g = 0), where the Laplace form sqrt(2 pi / g) / 2h
    would be unbounded."""
    g = np.maximum(np.asarray(curvature, dtype=float), 0.0)
    c = np.asarray(estimate, dtype=float)
    h = np.broadcast_to(np.asarray(half_width, dtype=float), g.shape)
    seen = g * h**2 > 1e-24
    if not np.any(seen):
        return 0.0
    g, c, h = g[seen], c[seen], h[seen]
    s = 1.0 / np.sqrt(g)
    lo, hi = (-h - c) / s, (h - c) / s
    flip = lo > 0  # both limits in the upper tail: use the mirrored (lower) tail, where log_ndtr is accurate
    lo, hi = np.where(flip, -hi, lo), np.where(flip, -lo, hi)
    log_hi, log_lo = log_ndtr(hi), log_ndtr(lo)
    log_mass = log_hi + np.log(-np.expm1(np.minimum(log_lo - log_hi, -1e-300)))
    return float(np.sum(0.5 * np.log(2 * math.pi) + np.log(s) - np.log(2 * h) + log_mass))


def nuisance_log_factor(singular_values: np.ndarray, projections: np.ndarray, max_unbalance_kg_m: float) -> float:
    """Occam factor of the unbalance: a uniform prior on a disc of radius `max_unbalance_kg_m` per disc, taken
    as a square of the same area on each identifiable real direction (the whitened unbalance columns'
    ``singular_values`` and the record's ``projections`` on them), widened on a direction the record
    determines well to cover its estimate where the record shows more. The bound on a nuisance is a
    normalisation, not a belief that a larger unbalance cannot occur: a box that excluded a well-determined
    estimate would charge the likelihood's far tail (a log evidence of 18000 for 30 g m against a 10 g m bound)
    and sink every class with an unbalance."""
    if not singular_values.size:
        return 0.0
    estimate, spread = projections / singular_values, 1.0 / singular_values
    bound = 0.5 * math.sqrt(math.pi) * max_unbalance_kg_m
    # widened to cover the estimate (and 3 sigma) on a direction the record determines well; a direction it
    # barely sees (sigma at or above the bound) keeps the bound, where the box cancels what fitting noise gains
    determined = np.clip(1.0 - spread / bound, 0.0, 1.0)
    half_width = bound + determined * np.maximum(np.abs(estimate) + 3.0 * spread - bound, 0.0)
    return log_box_factor(singular_values**2, estimate, half_width)
