"""DiagnosticsConfig: every threshold and tolerance of the diagnostics, frozen, with its reason."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DEFAULT_CONFIG", "DiagnosticsConfig"]


@dataclass(frozen=True)
class DiagnosticsConfig:
    """Settings of `diagnostics.pipeline.diagnose` (SI units)."""

    max_order: int = 8
    min_revolutions: float = 10.0
    """Fewer revolutions cannot separate the orders from each other and from noise."""
    min_samples_per_rev_factor: float = 2.5
    """The sample rate must exceed this factor times max_order times the speed (Nyquist with margin)."""

    # --- speed
    speed_search_hz: tuple[float, float] = (2.0, 250.0)
    """Spectral speed search when neither the machine nor the library bounds the speed (a warning says so)."""
    speed_range_margin: float = 0.1
    """The search covers the library's speed axis widened by this fraction on each side."""
    known_speed_refine: float = 0.02
    """A record's stated speed is refined from the spectrum within this fraction (a nameplate or set-point
    speed is rarely good to the 1e-4 that order 8 over 2 s needs)."""
    speed_disagreement: float = 0.01
    """A stated speed that differs from the keyphasor's by more than this fraction gets a warning."""
    max_drift_fraction: float = 0.01
    """Largest speed change over a record that the spectral estimate follows (a steady-state record)."""
    mains_hz: tuple[float, ...] = (50.0, 60.0)
    """Mains frequencies electrical pickup may come at; the plant's is whichever comb a record shows."""
    mains_harmonics: int = 10
    """Harmonics of the mains frequency treated as pickup (fundamental included)."""
    line_snr: float = 16.0
    """A whitened spectral line counts as present above this power ratio to its local noise floor (4 sigma)."""

    # --- keyphasor
    keyphasor_hysteresis: float = 0.2
    """Thresholds at 0.5 -+ this fraction of the pulse height: noise on a slow edge cannot double-trigger."""
    phase_error_rad: float = 2e-3
    """Least timing error of a keyphasor edge, as shaft angle (about a tenth of a sample at 8 kHz and 50 Hz);
    the measured jitter of the edges is used when larger."""

    # --- static gap (order 0 of lateral probes)
    gap_uncertainty_m: float = 30e-6
    """Uncertainty of a probe's static reading without a reference (slow-roll or cold) gap: gaps are set to
    within some tens of um at installation, and oil-film lift and thermal growth move the journal by as much
    between standstill and running. The model has neither gravity nor oil-film lift."""

    # --- model error
    model_error: float = 0.01
    """Least relative error of the linear basis model (nonlinearity, interpolation): what the model is
    trusted to on its own rig."""
    max_model_error: float = 1.0
    """Largest relative model error the fit may infer from a record (a rig model of a real machine is
    often 10-50 % off in amplitude near resonances): beyond it the model explains nothing."""
    rig_scale_uncertainty: float = 0.15
    """Relative 1-sigma uncertainty of a signature's magnitude from the rig's constants (bearing, coupling and
    damper coefficients of a real machine are known to 20-30 %). A stiffer or softer rig rescales a signature
    as a whole, which the fit absorbs into the estimate and leaves no residual, so no inferred model error
    can show it: it enters the offset and angle intervals in quadrature, stated, not inferred."""
    floor_lateral_m: float = 0.05e-6
    """Absolute model-error floor of a lateral line: probe runout after slow-roll compensation, bearing
    nonlinearity and gravity give unmodelled lateral lines of this size on any real machine."""
    floor_torsional_rad: float = 0.1e-6
    """Absolute model-error floor of a torsional line: tooth-spacing errors and the instantaneous line of
    centres under the unbalance whirl (3-50 nrad, measured on an independent implementation of the model)
    give unmodelled torsional lines of this size."""
    model_tolerance: float = 0.5
    """Mismatch of a predicted line (as a fraction of the prediction) that still counts as explained when the
    fit's explained fraction is judged: a rig model of a real machine gets a line's size right to about this."""
    min_explained_fraction: float = 0.7
    """The model tier answers only if one of its plausible fits (`plausible_probability`) explains at least
    this fraction of the record's signal energy above noise (and the best leaves no misalignment indicator of
    the rules unexplained); else the model-free tier does."""
    plausible_probability: float = 0.01
    """A condition this probable or more counts when the model's adequacy is judged: where the evidence cannot
    choose between healthy and a weak unbalance, the likeliest (healthy) leaves the weak 1X unexplained
    although the model (its unbalance fit) explains it."""
    fit_p_value_warning: float = 1e-3
    """Below this goodness-of-fit p-value (at the trusted model error) the diagnosis warns that the model
    does not fit the record to within its noise and states the model error it inferred."""

    detection_sigma: float = 5.0
    """A misalignment component is detectable when it moves the fit by this many noise standard deviations."""
    max_offset_m: float = 1.0e-3
    max_angle_rad: float = 20e-3
    max_unbalance_kg_m: float = 10e-3
    """Bounds of the uniform priors used for the model evidence."""
    direction_ambiguity_chi2: float = 9.0
    """Without a keyphasor, the misalignment's direction and its opposite (start phase + pi) differ only in the
    even orders and the static shift; when the mirrored mode fits within this chi-square (3 sigma) of the best,
    only the axis (modulo pi) is reported, with a warning."""
    start_phase_steps: int = 36
    """Grid of the unknown start phase when there is no keyphasor (refined afterwards)."""
    direction_steps: int = 12
    """Grid of the misalignment direction over half a turn (the response to the opposite direction is the
    negative; refined afterwards)."""

    # --- rules and the model-free tier
    iso_boundaries_um_sqrt_rpm: tuple[float, float, float] = (4800.0, 9000.0, 13200.0)
    """Zone boundaries A/B, B/C, C/D of shaft relative displacement, S_pp = value / sqrt(rpm) (ISO 7919-3)."""
    rule_2x_1x: float = 0.5
    """The classic rule: lateral 2X above half of 1X near a coupling suggests misalignment."""
    rule_significance: float = 5.0
    """A line counts for the rules when its amplitude exceeds this many times its noise floor (RMS)."""
    rule_phase_window_deg: float = 40.0
    """A phase difference across the coupling within this of 180 deg (1X or 2X, both sides significant)."""
    rule_torsional_odd_even: float = 2.0
    """Torsional odd orders (1, 3, 5X) at least this times the even ones: the gear-mesh square-wave torque."""
    rule_1x_dominance: float = 0.8
    """A steady 1X carrying this fraction of the dynamic line energy reads as unbalance."""
    model_free_confidence: float = 0.6
    """Confidence of a model-free verdict backed by one rule; two agreeing rules give the next value."""
    model_free_confidence_agreeing: float = 0.75


DEFAULT_CONFIG = DiagnosticsConfig()
