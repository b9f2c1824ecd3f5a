"""twin.ledger: what a restarted agent gets back."""

from __future__ import annotations

import numpy as np

from twin.ledger import QueueLedger


def test_owed_is_last_report_plus_deliveries_since() -> None:
    led = QueueLedger(2)
    led.delivered(0, np.array([100, 7]))
    led.delivered(1, np.array([50, 0]))
    assert led.owed(0) == 150 and led.owed(1) == 7  # nothing reported yet: everything delivered
    led.reported(0, 0, 30)  # served slot 0, holds 30 after it
    assert led.owed(0) == 30 + 50
    led.reported(0, 0, 999)  # a repeated report changes nothing
    led.reported(0, -5, 999)
    assert led.owed(0) == 80
    led.delivered(2, np.array([20, 0]))
    led.reported(0, 2, 10)
    assert led.owed(0) == 10
    assert led.restore(0) == 10 and led.owed(0) == 0  # handed over once
    assert led.restore(1) == 7 and led.restore(1) == 0
    led.reported(5, 3, 1)  # an unknown UAV is ignored
