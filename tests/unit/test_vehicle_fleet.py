"""twin.fleet.VehicleFleet: the twin's record of where each real vehicle reported being, and which it waits for."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from protocol.messages import UavPose
from twin.fleet import VehicleFleet


def pose(k: int, slot: int, x: float, y: float) -> UavPose:
    return UavPose(slot=slot, uav_id=k, x_m=x, y_m=y, alt_m=80.0, target_x_m=x, target_y_m=y, lat_deg=22.3,
                   lon_deg=114.2)


def test_reports_place_the_vehicles_and_old_ones_are_refused() -> None:
    f = VehicleFleet(np.array([[10.0, 20.0], [30.0, 40.0]]))
    assert f.waiting_for(0, [0, 1]) == [0, 1]
    assert f.take(pose(0, 0, 11.5, 19.25)) is None
    assert f.waiting_for(0, [0, 1]) == [1] and f.waiting_for(0, [0]) == []
    assert f.xy.tolist() == [[11.5, 19.25], [30.0, 40.0]]  # not yet reported: where the twin started it
    assert f.take(pose(0, 0, 99.0, 99.0)) == "stale" and f.take(pose(0, 3, 12.0, 19.0)) is None
    assert f.take(pose(0, 2, 99.0, 99.0)) == "stale" and f.xy[0].tolist() == [12.0, 19.0]
    assert f.waiting_for(3, [0, 1]) == [1]


def test_a_vehicle_that_misses_a_slot_holds_covers_nothing_until_it_reports_again(
        caplog: pytest.LogCaptureFixture) -> None:
    f = VehicleFleet(np.zeros((3, 2)))
    for k in range(3):
        f.take(pose(k, 4, 5.0 * k, 1.0))
    caplog.set_level(logging.WARNING, "uavmec.twin")
    f.take(pose(0, 5, 1.0, 1.0))
    assert f.hold_late(5, [0, 1, 2], "none within 1 s") == [1, 2] and f.held == 2
    assert f.waiting_for(6, [0, 1, 2]) == [0]  # the held ones are not waited for
    assert f.hold_late(6, [0, 1, 2], "again") == [0] and f.held == 3
    assert sum("has not reported" in r.message for r in caplog.records) == 3  # once per hold
    live = np.array([True, True, False])
    assert f.active(live).tolist() == [False, False, False]
    assert f.xy[1].tolist() == [5.0, 1.0]  # holds where last seen
    f.take(pose(1, 9, 7.0, 2.0))
    assert f.active(live).tolist() == [False, True, False] and f.waiting_for(10, [0, 1, 2]) == [1]
    assert any("reports again" in r.message for r in caplog.records)
