"""The shaft speed without a keyphasor: a multi-order search in the machine's range, the harmonic ambiguity
resolved, electrical pickup told from the machine, and a least-squares refinement with its Cramer-Rao bound.

After Leclere, Andre and Antoni's multi-order probabilistic approach (MSSP 2016): every channel's spectrum is
whitened by its local noise floor (robust to coloured noise), the orders 1..8 of each candidate speed inside
the allowed range each give a likelihood of a line, and their product (a sum of logs) scores the candidate.
The harmonic ambiguity is resolved explicitly: among f/4 .. 4f of the best candidate, the one whose orders
explain the most line power wins, and of those that explain the same lines, the one with the strongest 1X
(residual unbalance always gives one). The plant's mains frequency (50 or 60 Hz, whichever comb shows) and its
harmonics are masked from the score and fitted as nuisances; speeds the masking hides are searched on a fine
grid near them. The speed and a linear drift are refined by maximising the energy orders 1..8 explain (least
squares on the prewhitened, decimated record); the uncertainty is the Cramer-Rao bound of that fit,
var(f) = 1 / sum over channels and orders of k^2 A_k^2 (2 pi)^2 sum (t - t_c)^2 / (2 sigma^2) (for one
sinusoid: 24 sigma^2 / (A^2 (2 pi)^2 N T^2)).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import minimize_scalar

from diagnostics.config import DiagnosticsConfig
from diagnostics.shaft import ShaftAngle

__all__ = ["estimate_speed"]

_ORDERS = tuple(range(1, 9))
DRIFT_EVIDENCE = 16.0
"""A drift is kept when it explains this much more whitened energy (4 sigma) than a steady speed."""
WEAK_LINES = 200.0
"""Below this whitened line energy (a line about 10 noise sigmas high) a frequency estimate nears its threshold
region, where outliers beyond the Cramer-Rao bound occur."""
MAINS_PENALTY_PER_CHANNEL = 4.0
MAINS_PENALTY_MARGIN = 16.0
"""Whitened energy a mains line fitted as a nuisance next to an order must explain to be preferred to taking it for
the machine's line: 2 per parameter and channel (Akaike: a line's cosine and sine), and a 4-sigma margin."""
SPEED_MODEL_FLOOR = 1e-5
"""Least relative uncertainty of a tacholess speed: a steady speed or a linear drift, on a record whitened by
an estimated floor, holds to about this (the largest errors on clean field-like records), however strong the
lines and small their Cramer-Rao bound."""
SEARCH_CANDIDATES = 3
"""Distinct peaks of the spectral score handed to the least-squares comparison..."""
SEARCH_PEAKS = 12
"""...found among at most this many of its best peaks."""
REFINE_SAMPLES = 1 << 13
"""The speed is refined on at most this many samples after decimation (orders 1..8 at 5 samples a cycle)."""


@dataclass(frozen=True)
class _Spectrum:
    """Whitened power of the record's vibration channels on a zero-padded grid: noise averages 1 per channel."""

    freqs: np.ndarray
    total: np.ndarray
    """(bins,): power over the local noise floor, summed over channels, with the mains lines masked."""
    n_channels: int
    resolution_hz: float
    """1 / the record's duration."""
    floor: np.ndarray
    """(channels, bins) mean noise power per bin of the windowed, padded spectrum."""
    window_energy: float
    """Sum of the squared window: a white noise of variance s^2 has floor s^2 times it."""
    mains_lines: tuple[float, ...]
    """Mains frequencies and harmonics (Hz) at which the record has a line."""
    mains_hz: float | None
    """The plant's mains frequency, if its pickup shows (50 or 60 Hz)."""
    mains_comb: tuple[float, ...]
    """Its harmonics (Hz) below 0.45 of the sample rate, lines or not: pickup too faint to be called a line
    still pulls a weak order sitting near it."""
    unmasked: np.ndarray
    """``total`` before the mains lines were masked."""
    _peaks: dict[int, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    def peaks(self, half: int) -> np.ndarray:
        """``total`` max-filtered over +-``half`` bins, kept: the search reads the same few widths hundreds of
        times per record."""
        if half not in self._peaks:
            from scipy.ndimage import maximum_filter1d

            self._peaks[half] = maximum_filter1d(self.total, size=2 * half + 1, mode="nearest")
        return self._peaks[half]

    def total_unmasked_at(self, f: float) -> float:
        return float(self.unmasked[int(round(f / self.df))])

    @property
    def df(self) -> float:
        return float(self.freqs[1])


def _whitened(data: np.ndarray, fs: float, config: DiagnosticsConfig, *, pad: int = 4) -> _Spectrum:
    """The record's spectrum whitened by each channel's local noise floor (medians over blocks of 64 cells,
    so a 1/f or shaped floor is followed), with the plant's mains lines masked and listed."""
    n = data.shape[1]
    nfft = pad * n
    window = np.hanning(n)
    power = np.abs(np.fft.rfft((data - data.mean(axis=1, keepdims=True)) * window, nfft, axis=1)) ** 2
    freqs = np.fft.rfftfreq(nfft, 1.0 / fs)
    block = 64 * pad
    m = power.shape[1] // block
    if m >= 3:
        medians = np.median(power[:, : m * block].reshape(power.shape[0], m, block), axis=2)
        centres = (np.arange(m) + 0.5) * block
        floor = np.array([np.interp(np.arange(power.shape[1]), centres, row) for row in medians])
    else:
        floor = np.repeat(np.median(power, axis=1, keepdims=True), power.shape[1], axis=1)
    floor = np.maximum(floor / math.log(2.0), 1e-300)  # median of an exponential variable: mean ln 2
    total = (power / floor).sum(axis=0)
    unmasked = total.copy()
    lobe = int(math.ceil(2.0 * fs / n / freqs[1]))  # the Hann window's main lobe half-width, in bins
    level = (1.0 + config.line_snr / math.sqrt(data.shape[0])) * data.shape[0]

    def present(f: float) -> bool:
        """A line at ``f`` itself (a local peak above the threshold), not a neighbour's skirt."""
        centre = int(round(f / freqs[1]))
        lo, hi = max(centre - lobe, 0), min(centre + lobe + 1, total.size)
        return bool(total[centre] > level and total[centre] >= 0.5 * total[lo:hi].max())

    def harmonics(mains: float) -> list[float]:
        return [h * mains for h in range(1, config.mains_harmonics + 1) if h * mains < 0.45 * fs]

    # a plant has one mains frequency: the one whose harmonics show more pickup; a line on the other one's
    # harmonics is the machine's (a 3600 rpm shaft in a 50 Hz plant)
    found = {m: [f for f in harmonics(m) if present(f)] for m in config.mains_hz}
    mains = max(config.mains_hz,
                key=lambda m: (len(found[m]), sum(unmasked[int(round(f / freqs[1]))] for f in found[m])))
    lines = found[mains] if found[mains] else []
    for f in harmonics(mains) if lines else []:
        centre = int(round(f / freqs[1]))
        lo, hi = max(centre - lobe, 0), min(centre + lobe + 1, total.size)
        if f in lines:
            # a strong line's skirt reaches past the main lobe: mask it down to the noise, or to the valley
            # where another line (perhaps the machine's, near the mains frequency) rises
            while lo > 0 and level < total[lo - 1] <= total[lo]:
                lo -= 1
            while hi < total.size and level < total[hi] <= total[hi - 1]:
                hi += 1
        total[lo:hi] = data.shape[0]
    return _Spectrum(freqs=freqs, total=total, n_channels=data.shape[0], resolution_hz=fs / n, floor=floor,
                     window_energy=float(np.sum(window**2)), mains_lines=tuple(lines), unmasked=unmasked,
                     mains_hz=mains if lines else None, mains_comb=tuple(harmonics(mains)) if lines else ())


def _prewhitened(data: np.ndarray, spectrum: _Spectrum) -> np.ndarray:
    """The record filtered by the inverse of each channel's noise spectrum: unit white noise per sample, so a
    1/f or shaped floor weighs every order by the noise it actually sits in. The filter is applied to the
    record zero-padded to twice its length: filtered circularly, a line that is not periodic in the record
    would wrap its end onto its start and bias the speed (by about 1e-6 of it, some hundred Cramer-Rao
    bounds on a clean record)."""
    from scipy.fft import irfft, next_fast_len, rfft, rfftfreq

    n = data.shape[1]
    nfft = next_fast_len(2 * n, real=True)
    centred = data - data.mean(axis=1, keepdims=True)
    spectra = rfft(centred, nfft, axis=1)
    bins = rfftfreq(nfft, 1.0 / (2.0 * spectrum.freqs[-1]))
    floor = np.array([np.interp(bins, spectrum.freqs, row) for row in spectrum.floor])
    return irfft(spectra / np.sqrt(floor / spectrum.window_energy), nfft, axis=1)[:, :n]


def _order_power(spectrum: _Spectrum, candidates: np.ndarray, order: int, drift_fraction: float) -> np.ndarray:
    """Largest whitened power per channel within the line's width around ``order`` x candidate: the window's
    main lobe, widened by the smear of a speed drifting by ``drift_fraction`` over the record; zero where that
    order is above the Nyquist frequency."""
    total = spectrum.total
    df = spectrum.df
    idx = np.round(order * candidates / df).astype(int)
    halves = 2 + np.ceil(order * drift_fraction * 0.5 * candidates / df).astype(int)
    out = np.zeros(candidates.size)
    inside = idx < total.size - 1
    for half in np.unique(halves[inside]):
        pick = inside & (halves == half)
        out[pick] = spectrum.peaks(int(half))[idx[pick]]
    return out / spectrum.n_channels


def estimate_speed(data: np.ndarray, fs: float, bounds: tuple[float, float], config: DiagnosticsConfig, *,
              source: str) -> ShaftAngle | None:
    """The speed in ``bounds`` (None if no order stands out).

    Candidates: the multi-order score on the spectrum with the mains lines masked, and, for speeds the masking
    hides (within a few resolutions of the mains frequency or its harmonics), the best of a fine grid there.
    Each candidate is scored by the energy its orders and the mains lines fitted beside them explain, less a
    penalty per mains line (so a lone line at 50.03 Hz is a machine, a line at 49.8 Hz beside one at 50.00 Hz
    a machine beside pickup), and the best is refined with the same mains lines as nuisances.
    """
    n_channels = data.shape[0]
    spectrum = _whitened(data, fs, config)
    data = _prewhitened(data, spectrum)
    resolution = spectrum.resolution_hz
    common = _Decimated(data, fs, bounds[1])
    refiners: dict[tuple[float, ...], _Refiner] = {}
    scored: list[_Candidate] = []

    def refiner(lines: tuple[float, ...]) -> _Refiner:
        if lines not in refiners:
            refiners[lines] = _Refiner(common, lines)
        return refiners[lines]

    def lines_apart(f: float) -> tuple[float, ...]:
        """The mains lines no order of ``f`` covers (one it covers cannot be told from the order)."""
        return tuple(m for m in spectrum.mains_lines if min(abs(m - k * f) for k in _ORDERS) > 0.1 * resolution)

    def score(f: float, explained: float, fitted: _Refiner, lines: tuple[float, ...]) -> None:
        """Energy the orders and the lines explain together, less a penalty for each line within two
        resolutions of an order: such a line competes with the machine's own and must earn its place as pickup.
        Pickup far from every order is there whatever the machine's speed, and free."""
        competing = sum(1 for m in lines if min(abs(m - k * f) for k in _ORDERS) < 2.0 * resolution)
        cost = (MAINS_PENALTY_PER_CHANNEL * n_channels + MAINS_PENALTY_MARGIN) * competing
        coef, _ = fitted.fit(f, 0.0)
        first = 0.5 * fitted.tc.size * float(np.sum(coef[0] ** 2 + coef[1] ** 2))
        scored.append(_Candidate(explained + fitted.mains_energy - cost, f, lines, first))

    def explains_lines(f: float) -> bool:
        """Its orders explain more than noise once the mains lines beside them are fitted."""
        fitted = refiner(lines_apart(f))
        return fitted.captured(f, 0.0) > fitted.noise_energy(sigmas=4.0)

    for found in _search(spectrum, bounds, config, explains_lines):
        lines = lines_apart(found)
        score(found, refiner(lines).captured(found, 0.0), refiner(lines), lines)
    # the masking hides speeds only near the plant's mains lines, and only where some were found
    centres = [spectrum.mains_hz * r for r in (0.5, 1.0, 2.0)] if spectrum.mains_hz is not None else []
    for c in centres:
        zone = np.arange(c - 2.5 * resolution, c + 2.5 * resolution, 0.25 * resolution)
        zone = zone[(zone >= bounds[0]) & (zone <= bounds[1])]
        if not zone.size:
            continue
        for lines in (lines_apart(c), spectrum.mains_lines):  # the zone's lines as the machine's, or as pickup
            fitted = refiner(lines)
            energy = np.array([fitted.captured(f, 0.0) for f in zone])
            i = int(np.argmax(energy))
            if 0 < i < zone.size - 1 or zone.size == 1:  # a maximum on the zone's edge is a skirt, not a line
                step = float(zone[1] - zone[0]) if zone.size > 1 else resolution
                lo, hi = max(zone[i] - step, bounds[0]), min(zone[i] + step, bounds[1])
                f = float(minimize_scalar(lambda x, r=fitted: -r.captured(x, 0.0), bounds=(lo, hi),
                                          method="bounded", options={"xatol": 1e-4 * step}).x)
                top = fitted.captured(f, 0.0)
                if top > fitted.significant_energy(config):
                    score(f, top, fitted, lines)
    if not scored:
        return _synchronous(data, fs, bounds, spectrum, config, source)
    chosen = _choose(scored, n_channels, resolution)
    best = chosen.speed_hz
    lines = tuple(m for m in chosen.lines if m in lines_apart(best))
    faint = [m for m in spectrum.mains_comb if m not in spectrum.mains_lines  # the rest of the comb, apart from
             and min(abs(m - k * best) for k in _ORDERS) > 0.1 * resolution]  # the orders, fitted too
    lines = tuple(sorted(lines + tuple(faint)))
    angle = _Refiner(_Decimated(data, fs, best), lines).refine(best, spectrum.df, config, source=source)
    mean = angle.mean_speed_hz(data.shape[1] / fs)
    on_mains = [m for m in spectrum.mains_lines if abs(m - mean) <= 0.1 * resolution]
    if on_mains:
        angle = _on_mains(angle, on_mains[0], resolution)
    return angle


class _Candidate(NamedTuple):
    score: float
    """Whitened energy the candidate's orders and mains lines explain, less the lines' costs."""
    speed_hz: float
    lines: tuple[float, ...]
    """Mains lines fitted beside the orders."""
    first_order: float
    """Whitened energy of its 1X."""


def _choose(scored: list[_Candidate], n_channels: int, resolution_hz: float) -> _Candidate:
    """The best-scoring candidate; but of harmonically related ones (f/4 .. 4f) whose scores differ by less
    than a line's cost and 4 sigma of the orders' noise (they explain the same lines), the one with the
    strongest 1X, as in the search (a machine at 25 Hz whose 2X is a line at 50.07 Hz explains exactly what a
    machine at 50.07 Hz does)."""
    best = max(scored)
    tie = (MAINS_PENALTY_PER_CHANNEL * n_channels + MAINS_PENALTY_MARGIN
           + 4.0 * math.sqrt(4.0 * len(_ORDERS) * n_channels))
    family = [c for c in scored if best.score - c.score <= tie
              and any(abs(c.speed_hz - r * best.speed_hz) <= resolution_hz for r in _RATIOS)]
    return max(family, key=lambda c: c.first_order)


def _on_mains(angle: ShaftAngle, mains: float, resolution_hz: float) -> ShaftAngle:
    """A speed on a mains line, warned; a machine's 1X within a resolution (1 / duration) of pickup cannot be
    told from it, so its uncertainty is at least that."""
    return replace(angle, uncertainty_hz=max(angle.uncertainty_hz, resolution_hz)).warned(
        _synchronous_warning(mains, stated=angle.source == "known"))


def _synchronous_warning(mains: float, *, stated: bool) -> str:
    if stated:  # the operator said so: the machine does run there, and its 1X shares the line with any pickup
        return (f"the stated speed is the mains frequency ({mains:g} Hz): the 1X cannot be told from electrical "
                "pickup on the same line, so its amplitude and phase may carry some")
    return (f"the shaft speed is the mains frequency ({mains:g} Hz): the machine runs synchronously, or what was "
            "taken for its 1X is electrical pickup; a keyphasor or a stated speed would tell")


def _synchronous(data: np.ndarray, fs: float, bounds: tuple[float, float], spectrum: _Spectrum,
                 config: DiagnosticsConfig, source: str) -> ShaftAngle | None:
    """When the only lines in range sit on the mains frequency: a machine running synchronously (a two-pole
    synchronous motor or a turbo-generator at 3000 or 3600 rpm) looks exactly like electrical pickup. The
    strongest such line is taken, with a warning; None if there is none."""
    inside = [f for f in spectrum.mains_lines if bounds[0] <= f <= bounds[1]]
    if not inside:
        return None
    best = inside[int(np.argmax([spectrum.total_unmasked_at(f) for f in inside]))]
    angle = _Refiner(_Decimated(data, fs, best), ()).refine(best, spectrum.df, config, source=source)
    return _on_mains(angle, best, spectrum.resolution_hz)


def _search(spectrum: _Spectrum, bounds: tuple[float, float], config: DiagnosticsConfig,
            accept: Callable[[float], bool]) -> list[float]:
    """The best few candidate speeds in ``bounds`` by the multi-order score on the masked spectrum (distinct
    peaks of it, each with the harmonic ambiguity resolved and its strongest line's peak interpolated, that
    ``accept`` takes); none if no order stands out. The skirts of strong mains lines beyond their masks make
    faint combs that can outscore a machine's lone 1X here: ``accept`` (least squares with the mains lines
    fitted) sees that they explain nothing, and the search looks further down."""
    df = spectrum.df
    candidates = np.arange(bounds[0], bounds[1] + 0.5 * df, 0.5 * df)
    candidates = candidates[candidates <= bounds[1]]
    powers = np.array([_order_power(spectrum, candidates, k, 0.0) for k in _ORDERS])
    score = np.sum(np.log1p(powers), axis=0)
    threshold = _threshold(spectrum, config)
    peaks: list[float] = []
    found: list[float] = []
    for i in np.argsort(score)[::-1]:
        if len(found) == SEARCH_CANDIDATES or len(peaks) == SEARCH_PEAKS:
            break
        if any(abs(candidates[i] - p) < 2.0 * spectrum.resolution_hz for p in peaks):
            continue  # the same peak of the score
        peaks.append(float(candidates[i]))
        f = _resolve_harmonic_ambiguity(spectrum, float(candidates[i]), bounds, config)
        f = _peak_speed(spectrum, f, config, spectrum.resolution_hz)
        # judged at the line's peak: the score's plateau is as wide as the window's main lobe, a weak line's
        # skirt (where the best candidate may sit) well below its peak
        peak = np.array([_order_power(spectrum, np.array([f]), k, 0.0)[0] for k in _ORDERS])
        if (np.any(peak > threshold) and all(abs(f - g) > 0.1 * spectrum.resolution_hz for g in found)
                and accept(f)):
            found.append(f)
    return found


def _peak_speed(spectrum: _Spectrum, f: float, config: DiagnosticsConfig, resolution_hz: float) -> float:
    """The speed at which the strongest order's line peaks near ``f`` (interpolated): the multi-order score is
    flat over a line's main lobe, the line itself is not."""
    best_power, best_f = -1.0, f
    df = spectrum.df
    for k in _ORDERS:
        half = int(math.ceil((2.0 * resolution_hz + 0.5 * k * config.max_drift_fraction * f) / df))
        centre = int(round(k * f / df))
        lo, hi = max(centre - half, 1), min(centre + half + 1, spectrum.total.size - 1)
        if hi - lo < 3:
            continue
        i = lo + int(np.argmax(spectrum.total[lo:hi]))
        if spectrum.total[i] <= best_power or i in (lo, hi - 1):
            continue
        a, b, c = np.log(np.maximum(spectrum.total[i - 1 : i + 2], 1e-300))
        shift = 0.5 * (a - c) / (a - 2 * b + c) if a - 2 * b + c < 0 else 0.0
        best_power, best_f = float(spectrum.total[i]), (i + shift) * df / k
    return best_f


def _threshold(spectrum: _Spectrum, config: DiagnosticsConfig) -> float:
    return 1.0 + config.line_snr / math.sqrt(spectrum.n_channels)


_RATIOS = (1 / 4, 1 / 3, 1 / 2, 2 / 3, 3 / 4, 1.0, 4 / 3, 3 / 2, 2.0, 3.0, 4.0)


def _resolve_harmonic_ambiguity(spectrum: _Spectrum, f: float, bounds: tuple[float, float],
                                config: DiagnosticsConfig) -> float:
    """Of f/4 .. 4f inside the bounds: those whose orders 1..8 explain every line another one explains (a
    machine at 48 Hz with a faint 1X beside strong 2X, 4X, 6X explains the 48 Hz line, one at 96 Hz cannot);
    of these, those within 10 % of the most line power; of those, the one with the strongest 1X (residual
    unbalance always gives one, so lines at 96, 192 and 288 Hz alone are a machine at 96 Hz)."""
    family = np.array([f * r for r in _RATIOS if r == 1.0 or bounds[0] <= f * r <= bounds[1]])
    threshold = _threshold(spectrum, config)
    powers = np.array([_order_power(spectrum, family, k, config.max_drift_fraction) for k in _ORDERS])
    lines = [frozenset(int(round(k * g / spectrum.resolution_hz)) for k, p in zip(_ORDERS, powers[:, i], strict=True)
                       if p > threshold) for i, g in enumerate(family)]
    lines = [_widened(s) for s in lines]
    complete = np.array([not any(lines[i] < lines[j] for j in range(family.size)) for i in range(family.size)])
    explained = np.sum(np.where(powers > threshold, powers, 0.0), axis=0)
    close = complete & (explained >= 0.9 * explained[complete].max())
    return float(family[close][np.argmax(powers[0][close])])


def _widened(resolutions: frozenset[int]) -> frozenset[int]:
    """Lines as multiples of the resolution, each with its neighbours: two candidates' orders at the same line
    may round to adjacent multiples."""
    return frozenset(r + d for r in resolutions for d in (-1, 0, 1))


class _Decimated:
    """The prewhitened record low-passed between 8X and 9X of ``speed_hz`` and decimated so that order 8 keeps
    about 5 samples a cycle, centred in time (t_c = 0 at its middle, so the mean speed and a linear drift are
    uncorrelated). Candidates compared with one another share one (made for the fastest of them): energies
    explained on differently filtered data are not comparable."""

    def __init__(self, data: np.ndarray, fs: float, speed_hz: float) -> None:
        from scipy.signal import firwin, oaconvolve, resample_poly

        centred = data - data.mean(axis=1, keepdims=True)
        # orders above 8 (a square-wave torque has many) would leak into the fit of orders 1..8: a linear-phase
        # low-pass between 8X and 9X of speeds near ``speed_hz`` removes them, then every q-th sample is kept;
        # first a cheap polyphase decimation to four times that band, so the sharp filter runs on fewer samples
        cutoff, width = 8.5 * speed_hz, 0.4 * speed_hz
        rate, offset = fs, 0.0
        q1 = int(fs // (4.0 * (cutoff + width)))
        if q1 >= 2 and centred.shape[1] > 64 * q1:
            edge1 = 8
            centred = resample_poly(centred, 1, q1, axis=1)[:, edge1:-edge1]
            rate, offset = fs / q1, edge1 * q1 / fs
        numtaps = int(3.6 * rate / width) | 1
        if cutoff + width < 0.5 * rate and numtaps < centred.shape[1] // 4:
            taps = firwin(numtaps, cutoff, width=width, fs=rate)
            edge = numtaps // 2  # the filter's start and end transients are cut off
            centred = oaconvolve(centred, taps[None, :], mode="same", axes=1)[:, edge:-edge]
            q = max(1, int(rate // (2.2 * (cutoff + width))))
            centred, offset, rate = centred[:, ::q], offset + edge / rate, rate / q
        n = min(centred.shape[1], REFINE_SAMPLES)
        start = (centred.shape[1] - n) // 2
        t = offset + (start + np.arange(n)) / rate
        self.rate = rate
        self.t_c = float(t.mean())
        self.tc = t - self.t_c
        # the data come prewhitened (unit noise per sample at ``fs``); the low-pass keeps the noise density, so
        # at the decimated rate a unit density is a variance of rate / fs per sample
        self.block = centred[:, start : start + n] / math.sqrt(rate / fs)


class _Refiner:
    """Least-squares speed refinement on a decimated record with mains lines fitted as nuisances.

    The lines are projected out once. The data must come prewhitened (`_prewhitened`), so that the captured
    energy is a log-likelihood and the Cramer-Rao bound holds.
    """

    def __init__(self, decimated: _Decimated, mains_lines: tuple[float, ...]) -> None:
        self.t_c = decimated.t_c
        self.tc = decimated.tc
        nuisance = [g(2 * math.pi * f * self.tc) for f in mains_lines if f < 0.45 * decimated.rate
                    for g in (np.cos, np.sin)]
        self.q = np.linalg.qr(np.stack(nuisance, axis=1))[0] if nuisance else np.zeros((self.tc.size, 0))
        along = self.q.T @ decimated.block.T
        self.mains_energy = float(np.sum(along**2))
        """Energy of the (whitened) record the mains lines explain."""
        self.data = decimated.block - (self.q @ along).T
        self.orders: tuple[int, ...] = _ORDERS
        """The orders fitted: all of 1..8 to compare candidates; the refinement keeps those that show."""

    def design(self, f: float, drift: float) -> np.ndarray:
        """cos and sin of the refiner's orders of phi = 2 pi (f tc + drift tc^2 / 2), the mains part projected
        out."""
        phi = 2.0 * math.pi * (f * self.tc + 0.5 * drift * self.tc**2)
        base = np.exp(1j * phi)
        design = np.empty((self.tc.size, 2 * len(self.orders)))
        power = base.copy()
        column = 0
        for k in range(1, self.orders[-1] + 1):
            if k in self.orders:
                design[:, column] = power.real
                design[:, column + 1] = power.imag
                column += 2
            power *= base
        return design - self.q @ (self.q.T @ design)

    def captured(self, f: float, drift: float) -> float:
        """Energy orders 1..8 of phi = 2 pi (f tc + drift tc^2 / 2) explain (least squares), summed over channels.

        Strong orders are not quite orthogonal over a record: demodulating each alone would let them leak into
        one another and waste a third of the accuracy; the normal equations are cheap (16 x 16).
        """
        design = self.design(f, drift)
        gram = design.T @ design
        rhs = design.T @ self.data.T
        try:
            factor = cho_factor(gram)
        except np.linalg.LinAlgError:
            return 0.0
        return float(np.sum(rhs * cho_solve(factor, rhs)))

    def fit(self, f: float, drift: float) -> tuple[np.ndarray, np.ndarray]:
        """Least-squares coefficients of the refiner's orders (2 x orders, channels) and their design."""
        design = self.design(f, drift)
        gram = design.T @ design
        coef = np.linalg.solve(gram + 1e-12 * np.trace(gram) / gram.shape[0] * np.eye(gram.shape[0]),
                               design.T @ self.data.T)
        return coef, design

    def noise_energy(self, *, sigmas: float) -> float:
        """Energy the orders' columns capture from noise alone, and ``sigmas`` of its spread (chi-squared)."""
        columns = 2 * len(self.orders) * self.data.shape[0]
        return columns + sigmas * math.sqrt(2.0 * columns)

    def significant_energy(self, config: DiagnosticsConfig) -> float:
        """Captured energy that noise alone would not give: a line of `line_snr` over the noise of 16 columns
        (the data are whitened: unit noise per sample and channel)."""
        return (2 * len(_ORDERS) + 4 * config.line_snr) * self.data.shape[0]

    def refine(self, f0: float, df: float, config: DiagnosticsConfig, *, source: str) -> ShaftAngle:
        """Maximise the captured energy over the mean speed (around ``f0``) and a linear drift."""
        span = float(self.tc[-1] - self.tc[0])
        drift_limit = config.max_drift_fraction * f0 / max(span, 1e-9)
        grid = np.linspace(f0 - 1.5 * df, f0 + 1.5 * df, 13)  # the coarse candidate may sit anywhere on a plateau
        self.orders = self._showing(f0)  # at the candidate, not at a maximum the empty orders' noise helped make
        f = float(grid[int(np.argmax([self.captured(x, 0.0) for x in grid]))])
        step = float(grid[1] - grid[0])
        f = float(minimize_scalar(lambda x: -self.captured(x, 0.0), bounds=(f - step, f + step), method="bounded",
                                  options={"xatol": 1e-7 * f0}).x)
        steady = self.captured(f, 0.0)
        f_d, drift = f, 0.0
        for _ in range(2):
            drift = float(minimize_scalar(lambda d, x=f_d: -self.captured(x, d),
                                          bounds=(-drift_limit, drift_limit), method="bounded",
                                          options={"xatol": 1e-6 * max(drift_limit, 1e-9)}).x)
            f_d = float(minimize_scalar(lambda x, d=drift: -self.captured(x, d), bounds=(f_d - step, f_d + step),
                                        method="bounded", options={"xatol": 1e-7 * f0}).x)
        if self.captured(f_d, drift) - steady > DRIFT_EVIDENCE:  # a drift only where the data ask for one
            f = f_d
        else:
            drift = 0.0
        coef, _ = self.fit(f, drift)
        uncertainty = max(self._crlb(f, drift, coef), SPEED_MODEL_FLOOR * f)
        excess = self.captured(f, drift) - 2 * len(self.orders) * self.data.shape[0]
        warnings = () if excess >= WEAK_LINES else (
            f"the speed rests on weak lines (their energy is {max(excess, 0.0):.0f} times the noise): treat it, and "
            "the phase of every order, with caution",)
        # back to the record's own time origin: phi(t) = 2 pi (f0' t + drift t^2 / 2) + phi0
        t_c = self.t_c
        return ShaftAngle(speed_hz=f - drift * t_c, uncertainty_hz=uncertainty, source=source, phase_known=False,
                          drift_hz_s=drift, phase0_rad=2.0 * math.pi * (-f * t_c + 0.5 * drift * t_c**2),
                          warnings=warnings)

    def _showing(self, f: float) -> tuple[int, ...]:
        """The orders whose lines show at ``f``: explaining 4 sigma more than the noise of their cosine and sine
        in every channel (at least the strongest). An order that is only noise adds nothing to the speed's
        information but, its phase turning k times faster, k times the noise to the fit's slope: a weak 1X
        beside seven empty orders would be pulled off by them."""
        coef, _ = self.fit(f, 0.0)
        n_channels = self.data.shape[0]
        energy = 0.5 * self.tc.size * np.sum(coef[0::2] ** 2 + coef[1::2] ** 2, axis=1)  # (orders,)
        noise = 2.0 * n_channels
        keep = [k for k, e in zip(self.orders, energy, strict=True) if e > noise + 4.0 * math.sqrt(2.0 * noise)]
        return tuple(keep) if keep else (self.orders[int(np.argmax(energy))],)

    def _crlb(self, f: float, drift: float, coef: np.ndarray) -> float:
        """Cramer-Rao bound of the mean speed from every channel's fitted orders, the data being whitened (unit
        noise): 1 / sum over channels of |d(model)/df|^2 once the part the orders' amplitudes and the mains
        lines could absorb is projected out. A 1X within a resolution of a fitted mains line thus knows little
        of its speed, however strong it is."""
        h = 1e-4 / max(float(self.tc[-1] - self.tc[0]), 1e-9)
        design = self.design(f, drift)
        slope = (self.design(f + h, drift) - self.design(f - h, drift)) / (2.0 * h) @ coef  # (samples, channels)
        basis = np.linalg.qr(design)[0]
        slope = slope - basis @ (basis.T @ slope)
        information = float(np.sum(slope**2))
        return 1.0 / math.sqrt(information) if information > 0 else math.inf
