"""LibraryBases: the speed range a table answers for, at its ends."""

from __future__ import annotations

import numpy as np
import pytest

from diagnostics.bases import LibraryBases
from diagnostics.errors import DiagnosticsError
from diagnostics.signatures import ChannelKey


def _table(low_hz: float, high_hz: float) -> LibraryBases:
    speeds = np.linspace(low_hz, high_hz, 6)
    values = (1.0 + 0.1j * speeds)[:, None, None, None] * np.ones((1, 1, 1, 3))
    channels = (ChannelKey(2, "shaft", "x"),)  # type: ignore[arg-type]
    return LibraryBases(speeds, ("unbalance_2",), channels, (0, 1, 2), values)


@pytest.mark.parametrize("speed_hz", [45.0 - 0.0001, 50.0001])
def test_a_speed_a_hair_beyond_the_table_s_end_is_inside(speed_hz):
    """A record's speed estimate of 50.0001 Hz against a table ending at 50 Hz: 2 ppm beyond, far inside what
    a speed estimate resolves; a 1e-9 tolerance sent such records to the model-free tier."""
    bases = _table(45.0, 50.0).at(speed_hz)
    assert bases.speed_hz == speed_hz
    assert bases.values[0, 0, 1] == pytest.approx(1.0 + 0.1j * speed_hz, rel=1e-12)  # a spline is exact on a line


@pytest.mark.parametrize("speed_hz", [44.99, 50.01])
def test_a_speed_beyond_the_table_is_refused_with_the_range(speed_hz):
    with pytest.raises(DiagnosticsError, match="outside the library's 2700-3000 rpm"):
        _table(45.0, 50.0).at(speed_hz)
