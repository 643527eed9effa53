"""Evidence rules and the model-free tier on hand-made order spectra with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from diagnostics.config import DiagnosticsConfig
from diagnostics.evidence import collect_evidence, near_coupling
from diagnostics.machine import MachineContext
from diagnostics.orders import OrderSpectrum
from diagnostics.rules import model_free_verdict, unexplained_indicators

NOISE = 1e-8
COUPLING = MachineContext(coupling_stations=(4, 5))


def _spectrum(name, kind, station, lines, static=0.0):
    c = np.zeros(9, dtype=complex)
    c[0] = static
    for k, value in lines.items():
        c[k] = value
    return OrderSpectrum(channel=name, kind=kind, station=station, probe_angle_rad=None, orders=tuple(range(9)),
                         coefficients=c, sigma=np.full(9, NOISE), pk_pk=2 * float(np.abs(c[1:]).sum()))


def _verdict(spectra, machine=COUPLING):
    evidence, _ = collect_evidence(spectra, 50.0, machine, DiagnosticsConfig())
    return model_free_verdict(spectra, evidence, DiagnosticsConfig()), evidence


def test_near_coupling_takes_the_coupling_and_its_neighbours():
    spectra = [_spectrum(f"s{s}", "lateral_x", s, {}) for s in (1, 3, 4, 5, 6, 8)]
    assert near_coupling(spectra, (4, 5)) == {3, 4, 5, 6}
    assert near_coupling(spectra, ()) == {1, 3, 4, 5, 6, 8}  # no coupling known: every probe counts


def test_a_2x_of_half_the_1x_near_the_coupling_is_parallel_misalignment():
    verdict, _ = _verdict([_spectrum("st3_x", "lateral_x", 3, {1: 2e-6, 2: 1.2e-6})])
    assert verdict.condition == "parallel_misalignment" and verdict.fired == ("lateral_2x_1x",)
    assert verdict.confidence == pytest.approx(0.6)
    away, _ = _verdict([_spectrum("st1_x", "lateral_x", 1, {1: 2e-6, 2: 1.2e-6}),
                        _spectrum("st3_x", "lateral_x", 3, {1: 2e-6})])
    assert away.condition != "parallel_misalignment"  # beyond the coupling's nearest probe, a 2X is not this rule's
    low, _ = _verdict([_spectrum("st3_x", "lateral_x", 3, {1: 2e-6, 2: 0.8e-6})])
    assert low.condition == "unbalance"  # 2X at 40 % of 1X: the 1X still carries 86 % of the energy


def test_dominant_torsional_odd_orders_are_the_papers_signature():
    verdict, _ = _verdict([_spectrum("st4_theta", "torsional", 4, {1: 2e-5, 3: 3e-5, 5: 5e-5, 2: 1e-6})])
    assert verdict.condition == "parallel_misalignment" and "torsional_odd_orders" in verdict.fired


def test_a_centreline_shift_counts_only_against_a_reference_gap():
    spectra = [_spectrum("st4_x", "lateral_x", 4, {1: 1e-6}, static=30e-6),
               _spectrum("st4_theta", "torsional", 4, {1: 2e-5, 3: 3e-5})]
    unreferenced, _ = _verdict(spectra)
    assert unreferenced.condition == "parallel_misalignment"
    referenced, evidence = _verdict(spectra, MachineContext(coupling_stations=(4, 5), reference_gaps_m={"st4_x": 0.0}))
    assert referenced.condition == "combined_misalignment" and referenced.confidence == pytest.approx(0.75)
    shift = next(e for e in evidence if e.rule == "centreline_shift")
    assert shift.observed == pytest.approx(30e-6) and shift.supports == "misalignment"


def test_a_steady_dominant_1x_is_unbalance_and_nothing_is_healthy():
    unbalance, _ = _verdict([_spectrum("st3_x", "lateral_x", 3, {1: 5e-6, 2: 0.3e-6}),
                             _spectrum("st6_x", "lateral_x", 6, {1: 3e-6})])
    assert unbalance.condition == "unbalance"
    healthy, _ = _verdict([_spectrum("st3_x", "lateral_x", 3, {1: 2 * NOISE})])
    assert healthy.condition == "healthy"


def test_content_no_rule_covers_is_unknown_and_says_what_it_is():
    verdict, _ = _verdict([_spectrum("st3_x", "lateral_x", 3, {1: 1e-6, 3: 5e-6})])
    assert verdict.condition == "unknown" and "3X at st3_x" in verdict.reason
    assert verdict.confidence < 0.5


def test_an_indicator_the_model_leaves_mostly_unexplained_is_found():
    spectra = [_spectrum("st3_x", "lateral_x", 3, {1: 2e-6, 2: 1.5e-6}),
               _spectrum("st4_theta", "torsional", 4, {1: 2e-5, 3: 3e-5})]
    rows = [("st3_x", 1), ("st3_x", 2), ("st4_theta", 1), ("st4_theta", 3)]
    explained = np.array([2e-6, 1.5e-6, 2e-5, 3e-5], dtype=complex)
    assert unexplained_indicators(spectra, rows, explained, COUPLING) == []
    only_1x = np.array([2e-6, 0.0, 2e-5 * 0.9, 3e-5 * 1.1], dtype=complex)  # a 10 % torsional mismatch is fine
    left = unexplained_indicators(spectra, rows, only_1x, COUPLING)
    assert len(left) == 1 and "lateral 2X at st3_x" in left[0]
    no_torsion = np.array([2e-6, 1.5e-6, 0.0, 0.0], dtype=complex)
    assert any("torsional odd orders" in item for item in unexplained_indicators(spectra, rows, no_torsion, COUPLING))


def test_radial_phase_opposed_across_the_coupling_is_a_parallel_offset():
    """Common practice: radial 1X/2X phase about 180 deg across the coupling is parallel (offset) misalignment
    (axial phase opposed would be angular; these records have no axial probes)."""
    spectra = [_spectrum("st4_x", "lateral_x", 4, {1: 2e-6, 2: 1.2e-6}),
               _spectrum("st5_x", "lateral_x", 5, {1: -2e-6, 2: -1.2e-6})]
    verdict, evidence = _verdict(spectra)
    phase = next(e for e in evidence if e.rule == "phase_across_coupling")
    assert abs(abs(phase.observed) - 180.0) < 1.0 and "parallel" in phase.note and "angular" not in phase.note
    assert verdict.condition == "parallel_misalignment"
    assert set(verdict.fired) == {"lateral_2x_1x", "phase_across_coupling"}
    assert verdict.confidence == pytest.approx(0.75)  # two agreeing indicators
    in_phase, _ = _verdict([spectra[0], _spectrum("st5_x", "lateral_x", 5, {1: 2e-6, 2: 1.2e-6})])
    assert in_phase.fired == ("lateral_2x_1x",) and in_phase.confidence == pytest.approx(0.6)


def test_the_phase_rule_reads_the_radial_1x_or_2x_only():
    """A strong 3X opposed across the coupling is not the phase rule's (it reads 1X and 2X)."""
    spectra = [_spectrum("st4_x", "lateral_x", 4, {1: 2e-6, 2: 1.2e-6, 3: 9e-6}),
               _spectrum("st5_x", "lateral_x", 5, {1: 2e-6, 2: 1.2e-6, 3: -9e-6})]
    _, evidence = _verdict(spectra)
    phase = next(e for e in evidence if e.rule == "phase_across_coupling")
    assert phase.note.startswith("1X") and abs(phase.observed) < 1.0


def test_torsional_odd_and_even_orders_are_sized_once_for_the_evidence_and_the_unexplained_check():
    from diagnostics.evidence import torsional_orders

    s = _spectrum("st4_theta", "torsional", 4, {1: 3e-5, 3: 4e-5j, 2: 6e-6, 4: 8e-6})
    t = torsional_orders(s)
    assert t.odd == pytest.approx(5e-5) and t.even == pytest.approx(1e-5)
    assert t.dominant() and not torsional_orders(s, odd_values=np.array([1e-6, 0.0, 0.0])).dominant()
    _, evidence = _verdict([s])
    item = next(e for e in evidence if e.rule == "torsional_odd_orders")
    assert item.observed == pytest.approx(t.odd) and item.threshold == pytest.approx(5 * t.noise)


def _referenced_pair(shift_3, shift_6, *, uncertainty=2e-6):
    spectra = [_spectrum("st3_y", "lateral_y", 3, {1: 3e-6}, static=shift_3),
               _spectrum("st6_y", "lateral_y", 6, {1: 3e-6}, static=shift_6)]
    machine = MachineContext(coupling_stations=(4, 5), reference_gaps_m={"st3_y": 0.0, "st6_y": 0.0},
                             reference_gap_uncertainty_m=uncertainty)
    return _verdict(spectra, machine)


def test_a_centreline_shift_across_the_coupling_is_judged_by_the_pair():
    """Opposite shifts either side of the coupling are an angle's; one probe's shift (its reference gap in
    error) or a common move of both (load, heat) is not, though it exceeds a single probe's threshold."""
    angle, evidence = _referenced_pair(12e-6, -12e-6)
    pair = next(e for e in evidence if e.rule == "centreline_across_coupling")
    assert angle.condition == "angular_misalignment" and "centreline_across_coupling" in angle.fired
    assert pair.observed == pytest.approx(12e-6) and pair.supports == "misalignment"
    one_sided, evidence = _referenced_pair(-0.9e-6, -12e-6)  # a field record's gap error, 6 sigma on st6 alone
    single = next(e for e in evidence if e.rule == "centreline_shift" and e.channel == "st6_y")
    assert abs(single.observed) > single.threshold and single.supports == "neutral"
    assert one_sided.condition not in ("angular_misalignment", "combined_misalignment")
    common, _ = _referenced_pair(15e-6, 16e-6)
    assert common.condition not in ("angular_misalignment", "combined_misalignment")


def test_an_unknown_verdict_names_the_lines_no_rule_explains_not_the_unbalance_s_1x():
    """1X on two probes (an unbalance's) and a 3X on one that takes more than a fifth of the line energy: the
    reason names the 3X and the 1X's share, not the 1X lines the unbalance rule does explain."""
    verdict, _ = _verdict([_spectrum("st1_x", "lateral_x", 1, {1: 3e-6}),
                           _spectrum("st8_x", "lateral_x", 8, {1: 2e-6, 3: 2e-6})])
    assert verdict.condition == "unknown"
    assert "3X at st8_x" in verdict.reason and "1X at" not in verdict.reason
    assert "carries 76 % of the lateral line energy, less than 80 %" in verdict.reason
    quiet, _ = _verdict([_spectrum("st3_x", "lateral_x", 3, {1: 0.2e-6})])  # 20 x the noise, under 5 x the floor
    assert quiet.condition == "healthy" and "the floor the rules trust (0.05 um lateral" in quiet.reason
