"""twin.ledger: what a restarted agent gets back, and reports it refuses."""

from __future__ import annotations

import numpy as np

from twin.ledger import QueueLedger


def test_owed_is_last_report_plus_deliveries_since() -> None:
    led = QueueLedger(2)
    led.delivered(0, np.array([100, 7]))
    led.delivered(1, np.array([50, 0]))
    assert led.owed(0) == 150 and led.owed(1) == 7  # nothing reported yet: everything delivered
    assert led.reported(0, 0, 30) is None  # served slot 0, holds 30 after it
    assert led.owed(0) == 30 + 50
    led.delivered(2, np.array([20, 0]))
    assert led.reported(0, 2, 10) is None
    assert led.owed(0) == 10
    assert led.restore(0) == 10 and led.owed(0) == 0  # handed over once
    assert led.restore(1) == 7 and led.restore(1) == 0


def test_repeated_old_future_and_unknown_reports_are_refused() -> None:
    led = QueueLedger(2)
    for t in range(3):
        led.delivered(t, np.array([10, 0]))
    assert led.reported(0, 1, 4) is None
    assert led.owed(0) == 4 + 10
    assert led.reported(0, 1, 999) == "duplicate"  # the same report again
    assert led.reported(0, 0, 999) == "stale"  # a replay of an older one
    assert led.reported(0, -5, 999) == "stale"
    # a slot the twin has not run: taken, it would drop the deliveries of slot 2 from what is owed
    assert led.reported(0, 3, 999) == "range"
    assert led.reported(0, 10**9, 999) == "range"
    assert led.reported(5, 1, 1) == "unknown_uav"
    assert led.owed(0) == 14 and led.acked_slot.tolist() == [1, -1]
    led.delivered(3, np.array([6, 0]))
    assert led.reported(0, 3, 2) is None and led.owed(0) == 2  # the real report of slot 3 still counts
