"""Model-based classification: fit each condition's linear model to the measured harmonics.

Every condition is a linear model of the observations (`diagnostics.observations`) given two angles:

| condition              | parameters                                                   |
|------------------------|--------------------------------------------------------------|
| healthy                | none                                                         |
| unbalance              | U_d (complex, per disc)                                      |
| parallel_misalignment  | offset a, direction psi, U_d                                 |
| angular_misalignment   | angle phi (angle-only basis), direction psi, U_d             |
| combined_misalignment  | a and phi (with-offset basis) along one direction psi, U_d   |

The direction psi of the misalignment (`diagnostics.directions`) is profiled over half a turn with a and phi
signed (the response to the opposite direction is the negative); without a keyphasor the start phase is
profiled too. Both are searched on a grid and refined. Unbalance is fitted in every model but the healthy
one (its unidentifiable directions, for layouts that cannot see it, are dropped).

Model error: each observation's variance is its noise and floors (`observations`) plus (eps^2 + (k dphi)^2)
|prediction|^2, with dphi the keyphasor's timing error and eps the relative model error, inferred per
condition by maximum likelihood between `model_error` (what the model is trusted to) and `max_model_error`.
So a rig that is 30 % off still fits, with intervals that say so, while a line the model does not predict
at all is never excused by it. A rig off by a common scale leaves no residual at all; its stated
uncertainty (`rig_scale_uncertainty`) is added to the offset and angle spreads in quadrature.

The models are compared by their evidence (uniform priors up to the configured bounds, the two angles
included), which gives calibrated probabilities and penalises a parameter the data do not need. The linear
parameters (offset, angle, unbalance) are integrated exactly over their prior box, per eigen-direction, so
no parameter's Occam factor exceeds its prior volume and one the record cannot see costs and gains nothing;
the angles take the same integral on the curvature of their profile likelihood. The unbalance's prior
bound widens to its estimate where the record shows more (a nuisance's bound is a normalisation). Fit
quality is reported as its own figures: the fraction of the signal energy above noise the fit explains,
and the goodness-of-fit p-value at the trusted model error. The detection limit of a
component is the size that would move the fit by ``detection_sigma`` standard deviations once the other
parameters have absorbed what they can.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.special import chdtrc

from diagnostics.bases import BASIS_ANGLE_ONLY, BASIS_ANGLE_WITH_OFFSET, BASIS_OFFSET, Bases
from diagnostics.config import DEFAULT_CONFIG, DiagnosticsConfig
from diagnostics.library import CONDITIONS, MISALIGNED_CONDITIONS
from diagnostics.machine import MachineContext
from diagnostics.observations import Observations, build_observations
from diagnostics.occam import log_box_factor, nuisance_log_factor
from diagnostics.orders import OrderSpectrum

__all__ = ["MODELS", "ConditionFit", "FitResult", "fit_conditions"]

MODELS: dict[str, tuple[str, ...]] = {
    "healthy": (),
    "unbalance": (),
    "parallel_misalignment": (BASIS_OFFSET,),
    "angular_misalignment": (BASIS_ANGLE_ONLY,),
    "combined_misalignment": (BASIS_OFFSET, BASIS_ANGLE_WITH_OFFSET),
}


@dataclass(frozen=True)
class ConditionFit:
    """One condition's best fit (SI). ``offset_m`` and ``angle_rad`` are signed along ``direction_rad``."""

    condition: str
    offset_m: float
    angle_rad: float
    offset_sigma_m: float
    angle_sigma_rad: float
    direction_rad: float
    """Axis of the misalignment, from vertical towards horizontal, in [0, pi)."""
    direction_sigma_rad: float
    chi2: float
    dof: int
    log_evidence: float
    start_phase_rad: float
    prediction: np.ndarray
    model_error: float
    """The relative model error of the dynamic orders inferred for this condition."""
    model_error_static: float
    """The same for the static part (order 0)."""
    sigma: np.ndarray
    """Final standard deviation per row (per real component)."""
    mirror_delta_chi2: float = math.inf
    """Without a keyphasor, chi-square of the mirrored mode (direction + pi with the start phase + pi, which
    leaves every odd order as it is and negates the even ones and the static shift) less the best fit's:
    small when the record cannot tell the misalignment's direction from its opposite. inf with a keyphasor
    or for a condition without misalignment."""


@dataclass(frozen=True)
class FitResult:
    """All condition fits, the posterior probabilities, fit quality and the detection limits."""

    fits: dict[str, ConditionFit]
    probabilities: dict[str, float]
    best: str
    p_value: float
    """Goodness of fit of the best condition at the trusted model error."""
    explained_fraction: float
    """Fraction of the record's signal energy above noise that the best fit explains, each line forgiven a
    mismatch of `model_tolerance` of its prediction (1 if there is no signal)."""
    explained_fraction_strict: float
    """The same with no line forgiven anything."""
    explained_fractions: dict[str, float]
    """`explained_fraction` of every condition's fit (the best one's is the figure above)."""
    detection_offset_m: float
    """Smallest offset the record reveals in any direction."""
    detection_angle_rad: float
    detection_offset_at_fit_m: float
    """The same along the best misaligned fit's direction (what the verdict is gated on)."""
    detection_angle_at_fit_rad: float
    observations: Observations

    @property
    def measured(self) -> np.ndarray:
        return self.observations.y

    @property
    def rows(self) -> tuple[tuple[str, int], ...]:
        return self.observations.rows


# --- linear algebra on whitened real vectors (real and imaginary parts stacked)

def _real(z: np.ndarray) -> np.ndarray:
    return np.concatenate([z.real, z.imag], axis=-1)


@dataclass(frozen=True)
class _Weights:
    """Whitening at one set of standard deviations, with the unbalance nuisance projected out."""

    w: np.ndarray
    b: np.ndarray
    """Whitened data with the nuisance projected out."""
    q: np.ndarray
    """Orthonormal identifiable nuisance directions (2n, r)."""
    nuisance_sv: np.ndarray
    b_norm2: float


def _weights(obs: Observations, sigma: np.ndarray, with_unbalance: bool) -> _Weights:
    w = np.concatenate([1.0 / sigma, 1.0 / sigma])
    b = _real(obs.y) * w
    q = np.zeros((b.size, 0))
    sv = np.zeros(0)
    if with_unbalance and obs.unbalance.shape[1]:
        cols = np.concatenate([obs.unbalance, 1j * obs.unbalance], axis=1)
        a = _real(cols.T).T * w[:, None]
        u, s, _ = np.linalg.svd(a, full_matrices=False)
        keep = s > 1e-9 * s.max() if s.size and s.max() > 0 else np.zeros(s.size, dtype=bool)
        q, sv = u[:, keep], s[keep]
        b = b - q @ (q.T @ b)
    return _Weights(w=w, b=b, q=q, nuisance_sv=sv, b_norm2=float(b @ b))


def _columns(obs: Observations, kinds: tuple[str, ...], psi: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Complex misalignment columns at every (tau, psi): shape (len(tau), len(psi), n, len(kinds))."""
    phase = np.exp(1j * np.outer(tau, obs.orders))  # (T, n)
    cols = [obs.directional[k].at(psi) for k in kinds]  # each (P, n)
    return np.stack([phase[:, None, :] * c[None, :, :] for c in cols], axis=-1)


def _projected(weights: _Weights, cols: np.ndarray) -> np.ndarray:
    """Whitened real columns with the nuisance projected out: (..., 2n, m)."""
    a = np.concatenate([cols.real, cols.imag], axis=-2) * weights.w[:, None]
    if weights.q.shape[1]:
        a = a - weights.q @ np.einsum("nr,...nm->...rm", weights.q, a)
    return a


def _solve_box(gram: np.ndarray, rhs: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Least squares min |b - A t|^2 (as gram, rhs) with |t_i| <= bounds_i, batched over leading axes (m <= 2)."""
    m = rhs.shape[-1]
    ridge = 1e-12 * np.trace(gram, axis1=-2, axis2=-1)[..., None, None] * np.eye(m) + 1e-300 * np.eye(m)
    theta = np.linalg.solve(gram + ridge, rhs[..., None])[..., 0]
    outside = np.any(np.abs(theta) > bounds, axis=-1)
    if not outside.any():
        return theta
    best = np.clip(theta, -bounds, bounds)

    def cost(t: np.ndarray) -> np.ndarray:
        return np.einsum("...i,...ij,...j->...", t, gram, t) - 2 * np.einsum("...i,...i->...", t, rhs)

    if m == 2:
        best_cost = cost(best)
        for fixed in (0, 1):
            free = 1 - fixed
            for edge in (-1.0, 1.0):
                t = np.zeros_like(theta)
                t[..., fixed] = edge * bounds[fixed]
                t[..., free] = np.clip((rhs[..., free] - gram[..., free, fixed] * t[..., fixed])
                                       / np.maximum(gram[..., free, free], 1e-300), -bounds[free], bounds[free])
                c = cost(t)
                better = c < best_cost
                best = np.where(better[..., None], t, best)
                best_cost = np.where(better, c, best_cost)
    return np.where(outside[..., None], best, theta)


def _profile(obs: Observations, weights: _Weights, kinds: tuple[str, ...], psi: np.ndarray, tau: np.ndarray,
             bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Chi-square (T, P) and the misalignment parameters (T, P, m) at every (tau, psi)."""
    a = _projected(weights, _columns(obs, kinds, psi, tau))
    gram = np.einsum("...nm,...nk->...mk", a, a)
    rhs = np.einsum("...nm,n->...m", a, weights.b)
    theta = _solve_box(gram, rhs, bounds)
    chi = weights.b_norm2 - 2 * np.einsum("...m,...m->...", theta, rhs) + np.einsum("...i,...ij,...j->...", theta,
                                                                                        gram, theta)
    return np.maximum(chi, 0.0), theta


# --- one condition

@dataclass(frozen=True)
class _Angles:
    psi: float
    tau: float


def _search(obs: Observations, weights: _Weights, kinds: tuple[str, ...], bounds: np.ndarray, phase_known: bool,
            config: DiagnosticsConfig, start: _Angles | None) -> _Angles:
    """Best (psi, tau): on the grid (unless refining from ``start``), then by alternating 1-D refinements."""
    fit_tau = not phase_known
    if start is None:
        psi_grid = np.arange(config.direction_steps) * math.pi / config.direction_steps
        tau_grid = (np.arange(config.start_phase_steps) * 2 * math.pi / config.start_phase_steps
                    if fit_tau else np.zeros(1))
        chi, _ = _profile(obs, weights, kinds, psi_grid, tau_grid, bounds)
        t_i, p_i = np.unravel_index(int(np.argmin(chi)), chi.shape)
        angles = _Angles(float(psi_grid[p_i]), float(tau_grid[t_i]))
        steps = (math.pi / config.direction_steps, 2 * math.pi / config.start_phase_steps)
    else:
        angles = start
        steps = (0.03, 0.03)

    def chi_at(psi: float, tau: float) -> float:
        return float(_profile(obs, weights, kinds, np.array([psi]), np.array([tau]), bounds)[0][0, 0])

    for _ in range(2 if fit_tau and start is None else 1):
        tau0, psi0 = angles.tau, angles.psi
        psi = minimize_scalar(lambda p, t=tau0: chi_at(p, t), bounds=(psi0 - steps[0], psi0 + steps[0]),
                              method="bounded", options={"xatol": 1e-4}).x
        angles = _Angles(float(psi), tau0)
        if fit_tau:
            tau = minimize_scalar(lambda t, p=float(psi): chi_at(p, t), bounds=(tau0 - steps[1], tau0 + steps[1]),
                                  method="bounded", options={"xatol": 1e-4}).x
            angles = _Angles(float(psi), float(tau))
    return angles


def _variance_scale(obs: Observations, prediction: np.ndarray, phase_error: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-row |prediction|^2 per real component (a real order 0 carries it whole), and the timing part."""
    scale = np.abs(prediction) ** 2 / obs.components
    return scale, scale * (obs.orders * phase_error) ** 2


@dataclass(frozen=True)
class _ModelError:
    """Relative model error of the static part (order 0: compliances, gaps, gains) and of the dynamic orders
    (receptances): separate physics, separate errors."""

    static: float
    dynamic: float

    def per_row(self, obs: Observations) -> np.ndarray:
        return np.where(obs.orders == 0, self.static, self.dynamic)


def _model_error(obs: Observations, residual: np.ndarray, prediction: np.ndarray, phase_error: float,
                 config: DiagnosticsConfig) -> _ModelError:
    """Maximum-likelihood relative model errors given the residual and the prediction (log grid), one for the
    static rows and one for the dynamic ones."""
    scale, timing = _variance_scale(obs, prediction, phase_error)
    e2 = np.abs(residual) ** 2  # sum over the real components of each row
    grid = np.geomspace(config.model_error, config.max_model_error, 25)
    found = []
    for rows in (obs.orders == 0, obs.orders > 0):
        if not np.any(scale[rows] > 0):
            found.append(config.model_error)
            continue
        var = obs.noise[None, rows] ** 2 + timing[None, rows] + grid[:, None] ** 2 * scale[None, rows]
        loglik = -0.5 * np.sum(e2[None, rows] / var + obs.components[None, rows] * np.log(var), axis=1)
        found.append(float(grid[int(np.argmax(loglik))]))
    return _ModelError(static=found[0], dynamic=found[1])


def _sigma(obs: Observations, prediction: np.ndarray, eps: _ModelError | float, phase_error: float) -> np.ndarray:
    scale, timing = _variance_scale(obs, prediction, phase_error)
    relative = eps.per_row(obs) if isinstance(eps, _ModelError) else eps
    return np.sqrt(obs.noise**2 + timing + relative**2 * scale)


@dataclass(frozen=True)
class _Solution:
    theta: np.ndarray
    nuisance: np.ndarray
    prediction: np.ndarray
    chi: float


def _solve_at(obs: Observations, weights: _Weights, kinds: tuple[str, ...], angles: _Angles,
              bounds: np.ndarray) -> _Solution:
    """The fit at fixed angles: parameters, the nuisance coefficients and the prediction."""
    n = obs.y.size
    cols = _columns(obs, kinds, np.array([angles.psi]), np.array([angles.tau]))[0, 0] if kinds \
        else np.zeros((n, 0), dtype=complex)
    a = _projected(weights, cols) if kinds else np.zeros((2 * n, 0))
    gram = a.T @ a
    rhs = a.T @ weights.b
    theta = _solve_box(gram, rhs, bounds) if kinds else np.zeros(0)
    full = np.concatenate([cols.real, cols.imag], axis=0) * weights.w[:, None] if kinds else np.zeros((2 * n, 0))
    b_full = _real(obs.y) * weights.w
    resid = b_full - full @ theta
    nuisance = weights.q.T @ resid if weights.q.shape[1] else np.zeros(0)
    fitted = full @ theta + (weights.q @ nuisance if weights.q.shape[1] else 0.0)
    real = fitted / weights.w
    prediction = real[:n] + 1j * real[n:]
    chi = float(np.sum((b_full - fitted) ** 2))
    return _Solution(theta=theta, nuisance=nuisance, prediction=prediction, chi=chi)


@dataclass(frozen=True)
class _Occam:
    """The evidence's parameter factors of one condition at its best angles (logs, relative to the likelihood
    at the unconstrained optimum of the linear parameters), and what the reported spreads need."""

    params: float
    """The misalignment parameters' factor (uniform priors on +-bounds)."""
    angles: float
    """The angles' factor (uniform on their ranges), on the profile likelihood of the angles."""
    chi_drop: float
    """chi-square at the box-constrained optimum less the unconstrained one (>= 0)."""
    cov: np.ndarray
    """Joint covariance of (params, psi[, tau]), the angles' priors as Gaussians of their width."""
    direction_sigma: float


def _occam(obs: Observations, weights: _Weights, kinds: tuple[str, ...], angles: _Angles, theta: np.ndarray,
           bounds: np.ndarray, phase_known: bool) -> _Occam:
    """Occam factors of the misalignment parameters and the angles, from the Jacobian of the whitened fit
    (Gauss-Newton, the nuisance projected out). The parameters are linear: their factor is the exact
    integral of the Gaussian likelihood over the prior box, per eigen-direction of the Gram matrix in
    prior-scaled units (exact for one parameter; for two, the box's projection on each eigen-direction is
    taken as its side). The angles' factor is the same integral on the curvature of their profile likelihood
    (the Schur complement of the information), centred at the optimum."""
    m = len(kinds)
    a = _jacobian(obs, weights, kinds, angles, theta, phase_known)
    info = a.T @ a
    ranges = np.array([math.pi] + ([] if phase_known else [2 * math.pi]))
    gram, cross, angular = info[:m, :m], info[:m, m:], info[m:, m:]
    rhs = a[:, :m].T @ weights.b
    unconstrained = np.linalg.pinv(gram) @ rhs
    step = theta - unconstrained
    chi_drop = max(float(step @ gram @ step), 0.0)
    scale = 2 * bounds  # parameters in units of their prior's width: the prior is the unit box
    curvature, vectors = np.linalg.eigh(gram * np.outer(scale, scale))
    params = log_box_factor(curvature, vectors.T @ (unconstrained / scale), 0.5)
    schur = angular - cross.T @ np.linalg.pinv(gram) @ cross
    curvature_a, _ = np.linalg.eigh(schur * np.outer(ranges, ranges))
    angles_factor = log_box_factor(curvature_a, np.zeros_like(curvature_a), 0.5)
    prior = np.zeros(info.shape[0])
    prior[m:] = 12.0 / ranges**2  # a uniform prior of width r has variance r^2 / 12
    cov = np.linalg.pinv(info + np.diag(prior))
    return _Occam(params=params, angles=angles_factor, chi_drop=chi_drop, cov=cov,
                  direction_sigma=math.sqrt(max(cov[m, m], 0.0)))


def _jacobian(obs: Observations, weights: _Weights, kinds: tuple[str, ...], angles: _Angles, theta: np.ndarray,
              phase_known: bool) -> np.ndarray:
    """Whitened, nuisance-projected Jacobian of the prediction with respect to (params, psi[, tau])."""
    psi, tau = np.array([angles.psi]), np.array([angles.tau])
    phase = np.exp(1j * obs.orders * angles.tau)
    cols = _columns(obs, kinds, psi, tau)[0, 0]
    d_psi = np.stack([obs.directional[k].derivative(psi)[0] for k in kinds], axis=-1) * phase[:, None]
    derived = [d_psi @ theta]
    if not phase_known:
        derived.append((1j * obs.orders[:, None] * cols) @ theta)
    return _projected(weights, np.concatenate([cols, np.stack(derived, axis=1)], axis=1))


def _gauss_newton(obs: Observations, weights: _Weights, kinds: tuple[str, ...], angles: _Angles, bounds: np.ndarray,
                  phase_known: bool, steps: int = 4) -> _Angles:
    """Joint Gauss-Newton steps on (psi, tau) from a grid or line-search optimum: the two can sit in a narrow
    diagonal valley (both turn the torsional orders) that alternating 1-D searches creep along."""

    def chi_theta(a: _Angles) -> tuple[float, np.ndarray]:
        chi, theta = _profile(obs, weights, kinds, np.array([a.psi]), np.array([a.tau]), bounds)
        return float(chi[0, 0]), theta[0, 0]

    chi, theta = chi_theta(angles)
    m = len(kinds)
    for _ in range(steps):
        jac = _jacobian(obs, weights, kinds, angles, theta, phase_known)
        cols = jac[:, :m]
        residual = weights.b - cols @ theta
        delta = np.linalg.lstsq(jac, residual, rcond=None)[0][m:]
        for shrink in (1.0, 0.5, 0.25):
            trial = _Angles(angles.psi + shrink * float(delta[0]),
                            angles.tau + (shrink * float(delta[1]) if not phase_known else 0.0))
            new_chi, new_theta = chi_theta(trial)
            if new_chi < chi:
                angles, chi, theta = trial, new_chi, new_theta
                break
        else:
            break
    return angles


def _systematic(obs: Observations, weights: _Weights, kinds: tuple[str, ...], angles: _Angles, theta: np.ndarray,
                eps: _ModelError, config: DiagnosticsConfig) -> np.ndarray:
    """Systematic spread of each misalignment parameter, beside the statistical one: a model error is a scale
    on the predicted lines, so the static rows' error (eps.static) shifts a parameter by eps.static times the
    share of it that the static rows determine, the dynamic rows' likewise (the two shares sum to the
    parameter; the two errors are independent physics, so they add in quadrature), and the rig's scale
    (`rig_scale_uncertainty`) moves the whole of it."""
    cols = _columns(obs, kinds, np.array([angles.psi]), np.array([angles.tau]))[0, 0]
    a = _projected(weights, cols)
    whitened = np.concatenate([cols.real, cols.imag], axis=0) * weights.w[:, None] @ theta
    static = np.concatenate([obs.orders == 0, obs.orders == 0])
    solve = np.linalg.pinv(a.T @ a) @ a.T
    shares = [solve @ np.where(rows, whitened, 0.0) for rows in (static, ~static)]
    return np.sqrt((eps.static * shares[0]) ** 2 + (eps.dynamic * shares[1]) ** 2
                   + (config.rig_scale_uncertainty * theta) ** 2)


def _fit(obs: Observations, condition: str, config: DiagnosticsConfig, phase_known: bool,
         phase_error: float) -> ConditionFit:
    kinds = MODELS[condition]
    with_unbalance = condition != "healthy"
    bounds = np.array([config.max_offset_m if k == BASIS_OFFSET else config.max_angle_rad for k in kinds])
    weights = _weights(obs, obs.noise, with_unbalance)
    angles = _search(obs, weights, kinds, bounds, phase_known, config, None) if kinds else _Angles(0.0, 0.0)
    for _ in range(2):  # the model error follows the prediction, the weights follow the model error
        sol = _solve_at(obs, weights, kinds, angles, bounds)
        eps = _model_error(obs, obs.y - sol.prediction, sol.prediction, phase_error, config)
        sigma = _sigma(obs, sol.prediction, eps, phase_error)
        weights = _weights(obs, sigma, with_unbalance)
    if kinds:
        angles = _search(obs, weights, kinds, bounds, phase_known, config, angles)
        angles = _gauss_newton(obs, weights, kinds, angles, bounds, phase_known)
    sol = _solve_at(obs, weights, kinds, angles, bounds)
    mirror_delta = math.inf
    if kinds and not phase_known:
        mirror = _gauss_newton(obs, weights, kinds, _Angles(angles.psi, angles.tau + math.pi), bounds, phase_known)
        mirror_chi, _ = _profile(obs, weights, kinds, np.array([mirror.psi]), np.array([mirror.tau]), bounds)
        mirror_delta = max(float(mirror_chi[0, 0]) - sol.chi, 0.0)
    comps = obs.components
    log_z = -0.5 * sol.chi - float(np.sum(comps * np.log(sigma)))
    direction_sigma = math.inf
    cov = np.zeros((len(kinds), len(kinds)))
    if kinds:
        occam = _occam(obs, weights, kinds, angles, sol.theta, bounds, phase_known)
        cov, direction_sigma = occam.cov, occam.direction_sigma
        log_z += 0.5 * occam.chi_drop + occam.params + occam.angles
    log_z += nuisance_log_factor(weights.nuisance_sv, sol.nuisance, config.max_unbalance_kg_m)
    r = weights.nuisance_sv.size
    turns = math.floor(angles.psi / math.pi)  # psi back into [0, pi): the response to psi + pi is the negative
    values = dict(zip(kinds, sol.theta * (-1.0) ** turns, strict=True))
    systematic = _systematic(obs, weights, kinds, angles, sol.theta, eps, config) if kinds else np.zeros(0)
    spreads = {k: math.hypot(math.sqrt(max(cov[i, i], 0.0)), float(systematic[i])) for i, k in enumerate(kinds)}
    angle_kind = BASIS_ANGLE_ONLY if BASIS_ANGLE_ONLY in kinds else BASIS_ANGLE_WITH_OFFSET
    n_params = len(kinds) + r + (1 if kinds else 0) + (0 if phase_known or not kinds else 1)
    dof = max(int(np.sum(comps)) - n_params, 1)
    return ConditionFit(
        condition=condition, offset_m=float(values.get(BASIS_OFFSET, 0.0)),
        angle_rad=float(values.get(angle_kind, 0.0)), offset_sigma_m=spreads.get(BASIS_OFFSET, 0.0),
        angle_sigma_rad=spreads.get(angle_kind, 0.0), direction_rad=angles.psi - turns * math.pi,
        direction_sigma_rad=direction_sigma, chi2=sol.chi, dof=dof, log_evidence=log_z,
        start_phase_rad=angles.tau, prediction=sol.prediction, model_error=eps.dynamic,
        model_error_static=eps.static, sigma=sigma, mirror_delta_chi2=mirror_delta)


# --- fit quality and detection limits

def _floors(obs: Observations, config: DiagnosticsConfig) -> np.ndarray:
    """Per row, the absolute model-error floor of its kind (`floor_lateral_m`, `floor_torsional_rad`)."""
    return np.where(obs.torsional, config.floor_torsional_rad, config.floor_lateral_m)


def _measurement_noise(obs: Observations, config: DiagnosticsConfig) -> np.ndarray:
    """Per row, the standard deviation (per real component) of what is random in an observation: the order's
    noise and, for order 0, the gap's uncertainty; the observation's sigma less its model-error floor. A
    noise-free channel keeps the ~100 dB resolution `observations` gives it."""
    variance = obs.noise**2 - _floors(obs, config) ** 2
    _, channel = np.unique([name for name, _ in obs.rows], return_inverse=True)
    largest = np.zeros(int(channel.max(initial=-1)) + 1)
    np.maximum.at(largest, channel, np.where(obs.orders > 0, np.abs(obs.y), 0.0))
    resolution = 1e-5 * largest[channel] + 1e-18
    return np.sqrt(np.maximum(variance, resolution**2))


def _quality(obs: Observations, fit: ConditionFit, measurement: np.ndarray, phase_error: float,
             config: DiagnosticsConfig) -> tuple[float, float, float]:
    """(explained fraction, strict explained fraction, p-value at the trusted model error) of a fit, given the
    rows' measurement noise (`_measurement_noise`).

    Both fractions are of the record's signal energy above noise, whitened as the fit weighs it (noise and
    floors). The energy pure noise would contribute is what the measurement noise gives at that weighting,
    not one unit per component: the floors make a whitened noise component much smaller than one. Below 5
    standard deviations of that noise energy (and 25) there is no signal to explain (fraction 1). The
    strict fraction counts every residual; the other forgives each line a mismatch up to `model_tolerance`
    of its prediction (a rig model of a real machine gets a line's size right to about that), so that it
    measures what the model leaves unexplained, not how well the rig is known: a line the model does not
    predict at all stays wholly unexplained.

    The p-value tests the residual against the measurement noise, the keyphasor's timing and the trusted
    model error once each line is forgiven its model-error floor (lines of that size are never evidence
    against the model): under the model, that statistic is at most chi-square with the fit's degrees of
    freedom, so the p-value is conservative.
    """
    comps = obs.components
    share = measurement**2 / obs.noise**2  # per real component, E[|noise|^2 / sigma^2]
    noise_share = float(np.sum(comps * share))
    # signal counts above 5 standard deviations of the noise energy's own fluctuation (and at least 25)
    no_signal = max(25.0, 5.0 * math.sqrt(2.0 * float(np.sum(comps * share**2))))
    signal = float(np.sum(np.abs(obs.y) ** 2 / obs.noise**2)) - noise_share
    residual = obs.y - fit.prediction
    size = np.abs(residual)
    forgiven = np.maximum(size - config.model_tolerance * np.abs(fit.prediction), 0.0)
    left_noise = noise_share * fit.dof / float(np.sum(comps))  # what the fit's residual keeps of the noise

    def fraction(r: np.ndarray) -> float:
        unexplained = float(np.sum(r**2 / obs.noise**2)) - left_noise
        return 1.0 if signal <= no_signal else float(np.clip(1.0 - max(unexplained, 0.0) / signal, 0.0, 1.0))

    scale, timing = _variance_scale(obs, fit.prediction, phase_error)
    trusted = measurement**2 + timing + config.model_error**2 * scale
    beyond_floor = np.maximum(size - _floors(obs, config), 0.0)
    chi = float(np.sum(beyond_floor**2 / trusted))
    return fraction(forgiven), fraction(size), float(chdtrc(fit.dof, chi))


def _detection_limit(obs: Observations, sigma: np.ndarray, kind: str, others: tuple[str, ...], psi: np.ndarray,
                     tau: float, config: DiagnosticsConfig) -> np.ndarray:
    """Size of the ``kind`` component at each direction ``psi`` that moves the fit by ``detection_sigma``
    once the unbalance and the ``others`` (at the same direction) are fitted."""
    weights = _weights(obs, sigma, True)
    target = _projected(weights, _columns(obs, (kind,), psi, np.array([tau])))[0, :, :, 0]  # (P, 2n)
    if others:
        o = _projected(weights, _columns(obs, others, psi, np.array([tau])))[0]  # (P, 2n, m)
        gram = np.einsum("pnm,pnk->pmk", o, o) + 1e-300 * np.eye(o.shape[-1])
        proj = np.linalg.solve(gram, np.einsum("pnm,pn->pm", o, target)[..., None])[..., 0]
        target = target - np.einsum("pnm,pm->pn", o, proj)
    norm = np.linalg.norm(target, axis=1)
    with np.errstate(divide="ignore"):
        return np.where(norm > 0, config.detection_sigma / norm, np.inf)


def fit_conditions(spectra: Sequence[OrderSpectrum], bases: Bases, *, phase_known: bool,
                   machine: MachineContext | None = None, phase_error_rad: float = 0.0,
                   config: DiagnosticsConfig = DEFAULT_CONFIG) -> FitResult:
    """Fit every condition to the measured harmonics and weigh them."""
    obs = build_observations(spectra, bases, machine or MachineContext(), config)
    phase_error = phase_error_rad if phase_known else 0.0
    fits = {c: _fit(obs, c, config, phase_known, phase_error) for c in CONDITIONS}
    log_z = np.array([fits[c].log_evidence for c in CONDITIONS])
    weights = np.exp(log_z - log_z.max())
    weights /= weights.sum()
    probabilities = {c: float(w) for c, w in zip(CONDITIONS, weights, strict=True)}
    best = CONDITIONS[int(np.argmax(log_z))]
    measurement = _measurement_noise(obs, config)
    explained, strict, p_value = _quality(obs, fits[best], measurement, phase_error, config)
    fractions = {c: explained if c == best else _quality(obs, fits[c], measurement, phase_error, config)[0]
                 for c in CONDITIONS}
    misaligned = max(MISALIGNED_CONDITIONS, key=lambda c: fits[c].log_evidence)
    reference = fits[best] if MODELS[best] else fits[misaligned]
    sigma = fits[best].sigma
    psi_grid = np.arange(config.direction_steps) * math.pi / config.direction_steps
    tau = reference.start_phase_rad
    offset_any = _detection_limit(obs, sigma, BASIS_OFFSET, (BASIS_ANGLE_WITH_OFFSET,), psi_grid, tau, config)
    angle_any = _detection_limit(obs, sigma, BASIS_ANGLE_ONLY, (), psi_grid, tau, config)
    psi = np.array([reference.direction_rad])
    offset_fit = _detection_limit(obs, sigma, BASIS_OFFSET, (BASIS_ANGLE_WITH_OFFSET,), psi, tau, config)[0]
    angle_fit = _detection_limit(obs, sigma, BASIS_ANGLE_ONLY, (), psi, tau, config)[0]
    return FitResult(fits=fits, probabilities=probabilities, best=best, p_value=p_value, explained_fraction=explained,
                     explained_fraction_strict=strict, explained_fractions=fractions,
                     detection_offset_m=float(np.max(offset_any)), detection_angle_rad=float(np.max(angle_any)),
                     detection_offset_at_fit_m=float(offset_fit), detection_angle_at_fit_rad=float(angle_fit),
                     observations=obs)
