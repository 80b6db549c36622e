"""Event metrics moved to avpviz.events; the old names still work."""

from __future__ import annotations

import numpy as np
import pytest

from avpviz import events, threshold


def test_threshold_still_exposes_the_event_names():
    for name in ("episodes", "event_metrics", "k_of_n"):
        assert getattr(threshold, name) is getattr(events, name)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        threshold.nope  # noqa: B018


def test_k_of_n_on_a_hand_built_series():
    alarms = np.array([1, 0, 1, 1, 0, 0, 1, 1, 1], dtype=bool)
    # 2 of the last 3: fires from the third sample on where two of three were alarms
    np.testing.assert_array_equal(events.k_of_n(alarms, 2, 3), [0, 0, 1, 1, 1, 0, 0, 1, 1])
