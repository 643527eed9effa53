"""The model-free tier: a verdict from the evidence rules alone, and the check that the model tier needs one.

When the rig model cannot explain a record (or the machine has no rig model), the condition is read from
the features by the rules a vibration analyst applies (ISO 13373-3 and common practice; see
`diagnostics.evidence`):

- misalignment, when a misalignment indicator fires: a lateral 2X of at least half the 1X near a coupling
  (common practice), or with it the radial 1X/2X phase opposed across the coupling (common practice: a
  parallel offset; axial phase opposed would be an angle, but records here have no axial probes), or
  dominant torsional odd orders (the paper's model's signature of an offset), or a centreline shift against
  the reference gap near the coupling (the paper's model's signature of an angle); indicators of both
  kinds make it combined;
- unbalance, when a steady 1X carries most of the significant line energy of the lateral probes;
- healthy, when no line stands above its noise and the floor the rules trust;
- unknown otherwise: the record has significant content none of these rules covers.

The confidence is stated, and lower than a model's: `model_free_confidence` for one indicator,
`model_free_confidence_agreeing` for two or more. No magnitude is given: only a model backs one.

`unexplained_indicators` applies the misalignment rules to what a model fit leaves unexplained: a model tier
whose fit leaves a misalignment indicator mostly (over half) unexplained hands over to this tier.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from diagnostics.config import DEFAULT_CONFIG, DiagnosticsConfig
from diagnostics.evidence import TORSIONAL_ODD, EvidenceItem, line_noise, near_coupling, significant, torsional_orders
from diagnostics.machine import MachineContext
from diagnostics.orders import OrderSpectrum

__all__ = ["RuleVerdict", "model_free_verdict", "unexplained_indicators"]

PARALLEL_RULES = ("lateral_2x_1x", "torsional_odd_orders")
"""Indicators of an offset: the classic lateral 2X/1X, and the paper's model's torsional odd orders."""
ANGULAR_RULES = ("centreline_shift", "centreline_across_coupling")
"""Indicators of an angle: the paper's model's centreline shift (its angular damper loaded by the angle), by
the pair of probes either side of the coupling where there is one, else by a single probe."""


@dataclass(frozen=True)
class RuleVerdict:
    """The model-free tier's answer: a condition, its stated confidence and why."""

    condition: str
    confidence: float
    reason: str
    fired: tuple[str, ...]


def model_free_verdict(spectra: Sequence[OrderSpectrum], evidence: Sequence[EvidenceItem],
                       config: DiagnosticsConfig = DEFAULT_CONFIG) -> RuleVerdict:
    """Classify a record from its evidence items (see the module docstring)."""
    fired = {e.rule for e in evidence if e.supports == "misalignment"}
    parallel = sorted(fired & set(PARALLEL_RULES))
    angular = sorted(fired & set(ANGULAR_RULES))
    opposed = any(e.rule == "phase_across_coupling" and "opposed" in e.note for e in evidence)
    if "lateral_2x_1x" in fired and opposed:  # radial phase opposed across the coupling: an offset
        parallel.append("phase_across_coupling")
    indicators = parallel + angular
    if indicators:
        condition = ("combined_misalignment" if parallel and angular else
                     "parallel_misalignment" if parallel else "angular_misalignment")
        confidence = config.model_free_confidence_agreeing if len(indicators) > 1 else config.model_free_confidence
        return RuleVerdict(condition, confidence, "misalignment indicators: " + ", ".join(indicators),
                           tuple(indicators))
    lines = _significant_lines(spectra, config)
    if not lines:
        return RuleVerdict("healthy", config.model_free_confidence,
                           f"no line stands {config.rule_significance:g} times above its noise and the floor the "
                           f"rules trust ({config.floor_lateral_m * 1e6:g} um lateral, "
                           f"{config.floor_torsional_rad * 1e6:g} urad torsional)", ())
    lateral = [s for s in spectra if s.kind.startswith("lateral")]
    share = ""
    if lateral:
        total = sum(float(np.sum(s.amplitude[1:][[significant(s, k, config) for k in range(1, len(s.orders))]] ** 2))
                    for s in lateral)
        first = sum(float(s.amplitude[1] ** 2) for s in lateral if significant(s, 1, config))
        if total > 0 and first >= config.rule_1x_dominance * total:
            return RuleVerdict("unbalance", config.model_free_confidence,
                               f"a steady 1X carries {100 * first / total:.0f} % of the lateral line energy", ())
        if total > 0 and first > 0:
            share = (f"; the lateral 1X (an unbalance's) carries {100 * first / total:.0f} % of the lateral line "
                     f"energy, less than {100 * config.rule_1x_dominance:.0f} %")
    names = {s.channel for s in lateral}
    unexplained = [line for line in lines if not (line[1] == 1 and line[0] in names)] or lines
    strongest = sorted(unexplained, key=lambda item: -item[2])[:3]
    text = ", ".join(f"{k}X at {name}" for name, k, _ in strongest)
    return RuleVerdict("unknown", 1.0 - config.model_free_confidence,
                       f"significant content no rule explains ({text}){share}", ())


def _significant_lines(spectra: Sequence[OrderSpectrum], config: DiagnosticsConfig) -> list[tuple[str, int, float]]:
    """(channel, order, amplitude / noise) of every significant dynamic line."""
    out = []
    for s in spectra:
        for k in range(1, len(s.orders)):
            if significant(s, k, config):
                out.append((s.channel, k, float(s.amplitude[k] / line_noise(s, k, config))))
    return out


def unexplained_indicators(spectra: Sequence[OrderSpectrum], rows: Sequence[tuple[str, int]],
                           prediction: np.ndarray, machine: MachineContext,
                           config: DiagnosticsConfig = DEFAULT_CONFIG) -> list[str]:
    """Misalignment indicators that a fit (``prediction`` on ``rows``) leaves mostly unexplained."""
    predicted = {row: complex(p) for row, p in zip(rows, prediction, strict=True)}
    near = near_coupling(spectra, machine.coupling_stations)
    found = []
    for s in spectra:
        if s.kind.startswith("lateral") and s.station in near:
            measured = complex(s.coefficients[2])
            residual = measured - predicted.get((s.channel, 2), 0.0)
            if (significant(s, 2, config, residual) and abs(residual) >= 0.5 * abs(measured)
                    and abs(residual) >= config.rule_2x_1x * float(s.amplitude[1])):
                found.append(f"lateral 2X at {s.channel} ({abs(residual) * 1e6:.3g} um unexplained)")
        elif s.kind == "torsional":
            measured = torsional_orders(s, config)
            residual = s.coefficients[list(TORSIONAL_ODD)] - np.array(
                [predicted.get((s.channel, k), 0.0) for k in TORSIONAL_ODD])
            left = torsional_orders(s, config, odd_values=residual)
            if (left.odd > config.rule_significance * left.noise and left.odd >= 0.5 * measured.odd
                    and measured.odd >= config.rule_torsional_odd_even * measured.even):
                found.append(f"torsional odd orders at {s.channel} ({left.odd * 1e6:.3g} urad unexplained)")
    return found
