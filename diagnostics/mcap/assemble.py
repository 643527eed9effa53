"""From the blocks of an MCAP file's channels to records: runs, gaps, common windows and their warnings.

A channel's blocks, sorted by their first-sample times, form runs of blocks that continue each other;
a gap, an overlap or a change of sample rate ends a run. The runs of a machine's channels are
intersected into windows covered by every channel, and each window becomes one record. When a machine
yields several windows they are **segments of one recording**: every one of them carries, in its
warnings, "segment i of n of one recording of machine ...", what broke the recording (which channel,
where, how long) and its own time span, and its provenance says the same. Each segment is diagnosed
on its own; none is dropped, and none is a silent second diagnosis.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from diagnostics.errors import RecordFormatError
from diagnostics.mcap.conventions import LOG_TIME_JITTER_FRACTION
from diagnostics.records import SI_UNIT, UNITS, Channel, Record

__all__ = ["ChannelBlocks", "assemble"]


@dataclass
class ChannelBlocks:
    """A waveform channel of the file and its blocks so far, in file order.

    Each block's samples are copied at once into one growing array (``samples``), so the message bytes are
    freed as the file is read: memory stays about the size of the samples, and the per-channel array
    needs no final concatenation when the blocks come in time order (as recorders write them).
    """

    topic: str
    machine: str
    station: int | None
    kind: str
    unit: str | None
    probe_angle_rad: float | None
    rate_hz: float | None
    decode: Any
    times_ns: list[int] = field(default_factory=list)
    sizes: list[int] = field(default_factory=list)
    rates_hz: list[float | None] = field(default_factory=list)
    sequences: list[int | None] = field(default_factory=list)
    samples: np.ndarray = field(default_factory=lambda: np.empty(0))
    filled: int = 0
    expected_blocks: int = 0
    """The channel's message count in the file's statistics (0 if unknown): sizes ``samples`` at its
    first block."""
    hint_cap: int = 0
    point_name: str | None = None
    """The measurement point the topic carries (`diagnostics.points`), which names the channel."""
    point_factor: float | None = None
    """SI per unit of the samples, from the point (its unit or sensitivity); None: the channel's unit."""
    point_unit: str | None = None
    """The unit the point's samples arrive in (V with a sensitivity): a block saying another is warned about."""
    """Most samples that hint may reserve (from the file's size and the read's sample limit)."""
    log_timed: bool = False
    """Some block had no time field: its time is the message's ``log_time``, which may jitter."""
    checked_rate_hz: float | None = None


@dataclass(frozen=True)
class _Run:
    start_ns: int
    rate_hz: float
    samples: np.ndarray


def _runs(info: ChannelBlocks, max_gap_samples: float, inferred: float | None, notes: list[str]) -> list[_Run]:
    """Contiguous runs of a channel's blocks; ``inferred`` is the rate of blocks that state none (the machine's
    estimate); what splits the runs goes into ``notes``."""
    info.samples.resize(info.filled, refcheck=False)
    times = np.asarray(info.times_ns, dtype=np.int64)
    sizes = np.asarray(info.sizes, dtype=np.int64)
    rates = np.array([np.nan if r is None else r for r in info.rates_hz], dtype=float)
    sequences = np.array([-1 if s is None else s for s in info.sequences], dtype=np.int64)
    offsets = np.concatenate(([0], np.cumsum(sizes)))
    order = np.argsort(times, kind="stable")
    samples = info.samples
    if not bool(np.all(order[1:] > order[:-1])):
        samples = np.concatenate([samples[offsets[i] : offsets[i + 1]] for i in order])
        times, sizes, rates, sequences = times[order], sizes[order], rates[order], sequences[order]
        offsets = np.concatenate(([0], np.cumsum(sizes)))
    samples.setflags(write=False)
    unknown = np.isnan(rates)
    if unknown.any():
        if inferred is None:
            raise RecordFormatError(f"channel {info.topic!r}: no sample rate in its messages or metadata, and too "
                                    "few blocks to infer it from their first-sample times")
        rates[unknown] = inferred
        notes.append(f"channel {info.topic!r}: sample rate {inferred:.6g} Hz inferred from the blocks' "
                     "first-sample times and sizes")
    jitter = LOG_TIME_JITTER_FRACTION * float(np.median(sizes)) if info.log_timed else 0.0
    runs = []
    for lo, hi in _run_bounds(times, sizes, rates, max(max_gap_samples, jitter)):
        rate = float(rates[lo])
        if lo:
            notes.append(f"channel {info.topic!r}: {_break(times, sizes, rates, sequences, lo)}")
        start = int(times[lo])
        if info.log_timed:  # the median offset of the run's blocks from their nominal times: robust to jitter
            count = offsets[lo:hi] - offsets[lo]
            start += round(float(np.median(times[lo:hi] - start - np.round(count / rate * 1e9).astype(np.int64))))
        runs.append(_Run(start, rate, samples[offsets[lo] : offsets[hi]]))
    return runs


def _break(times: np.ndarray, sizes: np.ndarray, rates: np.ndarray, sequences: np.ndarray, lo: int) -> str:
    """Why the run ends before block ``lo``: where, how long, how many blocks the sequence numbers miss."""
    where = f"at t = {times[lo] / 1e9:.6f} s"
    if rates[lo] != rates[lo - 1]:
        return f"sample rate changes from {rates[lo - 1]:.6g} to {rates[lo]:.6g} Hz {where}: record split"
    gap_s = (times[lo] - times[lo - 1]) / 1e9 - sizes[lo - 1] / rates[lo - 1]
    text = f"gap of {gap_s:.6g} s {where}" if gap_s > 0 else f"blocks overlap by {-gap_s:.6g} s {where}"
    if sequences[lo] >= 0 and sequences[lo - 1] >= 0 and sequences[lo] - sequences[lo - 1] > 1:
        text += f" ({sequences[lo] - sequences[lo - 1] - 1} blocks missing by their sequence numbers)"
    return text + ": record split"


def _run_bounds(times_ns: np.ndarray, sizes: np.ndarray, rates_hz: np.ndarray,
                max_gap_samples: float) -> list[tuple[int, int]]:
    """Index ranges [lo, hi) of blocks that continue each other: the run's rate, and each block starting
    within ``max_gap_samples`` of the time its run's samples so far reach (counted from the run's start, so
    a slow drift of the clock splits too). Vectorised over spans that grow geometrically."""
    n = times_ns.size
    bounds = []
    lo = 0
    while lo < n:
        rate = rates_hz[lo]
        tolerance_ns = max_gap_samples / rate * 1e9
        hi, span = n, 64
        while True:
            top = min(n, lo + span)
            count = np.concatenate(([0], np.cumsum(sizes[lo : top - 1])))
            expected = times_ns[lo] + np.round(count / rate * 1e9).astype(np.int64)
            ok = (rates_hz[lo:top] == rate) & (np.abs(times_ns[lo:top] - expected) <= tolerance_ns)
            bad = np.flatnonzero(~ok)
            if bad.size:
                hi = lo + int(bad[0])
                break
            if top == n:
                break
            span *= 4
        bounds.append((lo, max(hi, lo + 1)))
        lo = max(hi, lo + 1)
    return bounds


def _infer_rate(infos: list[ChannelBlocks]) -> float | None:
    """Samples per second of the blocks that state no rate, from their first-sample times, over all of a
    machine's channels (they share one rate): the median of size over spacing, refined over the steps that
    agree with it (within a quarter) as their summed sizes over their summed spacing, so the jitter of
    arrival-time stamps averages out instead of accumulating."""
    sizes_, steps_ = [], []
    for info in infos:
        if None not in info.rates_hz:
            continue
        order = np.argsort(np.asarray(info.times_ns, dtype=np.int64), kind="stable")
        times = np.asarray(info.times_ns, dtype=np.int64)[order]
        steps = np.diff(times) / 1e9
        valid = steps > 0
        sizes_.append(np.asarray(info.sizes, dtype=float)[order][:-1][valid])
        steps_.append(steps[valid])
    if not sizes_ or not sum(s.size for s in steps_):
        return None
    sizes, steps_s = np.concatenate(sizes_), np.concatenate(steps_)
    per_step = sizes / steps_s
    rough = float(np.median(per_step))
    agree = np.abs(per_step / rough - 1.0) < 0.25
    return float(np.sum(sizes[agree]) / np.sum(steps_s[agree]))


def _common_windows(per_channel: list[list[tuple[int, int]]]) -> list[tuple[int, int]]:
    """Intervals covered by every channel (the records of a machine): sorted two-pointer intersections."""
    windows = sorted(per_channel[0])
    for intervals in per_channel[1:]:
        other = sorted(intervals)
        merged, i, j = [], 0, 0
        while i < len(windows) and j < len(other):
            lo, hi = max(windows[i][0], other[j][0]), min(windows[i][1], other[j][1])
            if hi > lo:
                merged.append((lo, hi))
            if windows[i][1] < other[j][1]:
                i += 1
            else:
                j += 1
        windows = merged
    return windows


def _unit(info: ChannelBlocks, notes: list[str]) -> tuple[float, str]:
    family = "lateral" if info.kind.startswith("lateral") else info.kind
    unit = info.unit
    if unit is None:
        unit = SI_UNIT.get(family, "m")
        notes.append(f"channel {info.topic!r}: no unit given, {unit} assumed")
    if family not in UNITS or unit not in UNITS[family]:
        raise RecordFormatError(f"channel {info.topic!r}: unit {unit!r} is not a {family} unit")
    return UNITS[family][unit], unit


def assemble(channels: Mapping[int, ChannelBlocks | None], machines: Mapping[str, Mapping[str, str]],
             file_warnings: list[str], truncated: bool, max_gap_samples: float) -> list[Record]:
    """One record per machine and window covered by all its channels, each with the warnings that concern it.

    ``file_warnings`` (truncation, dropped chunks) go to every record; what one machine's channels say
    (rates inferred, gaps, units assumed) to that machine's records; the machine-level notes are also
    appended to ``file_warnings``.
    """
    by_machine: dict[str, list[ChannelBlocks]] = defaultdict(list)
    for info in channels.values():
        if info is not None and info.times_ns:
            by_machine[info.machine].append(info)
    shared = list(file_warnings)
    records = []
    for machine, infos in sorted(by_machine.items()):
        notes: list[str] = []
        inferred = _infer_rate(infos)
        runs = {info.topic: _runs(info, max_gap_samples, inferred, notes) for info in infos}
        units = {info.topic: (info.point_factor, "") if info.point_factor is not None else _unit(info, notes)
                 for info in infos}
        rates = {run.rate_hz for r in runs.values() for run in r}
        if len(rates) > 1:
            raise RecordFormatError(f"machine {machine!r}: its channels have different sample rates {sorted(rates)}")
        rate = rates.pop()
        spans = [[(run.start_ns, run.start_ns + round(run.samples.size / rate * 1e9)) for run in r]
                 for r in runs.values()]
        windows = [(s, e) for s, e in _common_windows(spans) if round((e - s) * rate / 1e9) >= 2]
        speed = machines.get(machine, {}).get("speed_hz")
        broken = [n for n in notes if "record split" in n]
        file_warnings.extend(notes)
        for index, (start, end) in enumerate(windows, start=1):
            n = int(round((end - start) * rate / 1e9))
            chans = []
            for info in infos:
                factor, _ = units[info.topic]
                for run in runs[info.topic]:
                    offset = int(round((start - run.start_ns) * rate / 1e9))
                    if 0 <= offset and offset + n <= run.samples.size:
                        part = run.samples[offset : offset + n]
                        chans.append(Channel(name=info.point_name or
                                             info.topic.strip("/").split("/", 1)[-1].replace("/", "_"),
                                             kind=info.kind, samples=part if factor == 1.0 else part * factor,
                                             station=info.station, probe_angle_rad=info.probe_angle_rad))
                        break
            span = f"t0={start / 1e9:.6f} s, {n / rate:.6g} s"
            segment: list[str] = []
            provenance = f"mcap: {machine} {span}"
            if len(windows) > 1:
                segment = [f"segment {index} of {len(windows)} of one recording of machine {machine!r} ({span}), "
                           f"diagnosed on its own: " + "; ".join(broken or ["its channels cover different times"])]
                provenance += f", segment {index} of {len(windows)}"
            records.append(Record(
                machine_id=machine, sample_rate_hz=rate, channels=tuple(chans),
                speed_hz=float(speed) if speed else None, start_ns=start,
                provenance=(provenance + (" (truncated recording)" if truncated else ""),),
                warnings=(*shared, *segment, *(w for w in notes if w not in broken or len(windows) == 1))))
    return records
