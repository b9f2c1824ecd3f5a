"""Simulated flight controller: flight model, setpoint validation, telemetry, battery, signing."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from core.config import Scenario
from protocol import mavlink as pm
from protocol.mavlink import mavlink2
from twin.flight_controller import BatteryModel, FlightControllerBank, SimulatedFlightController, TelemetryRates

SCN = Scenario()


def _fc(**kw: Any) -> SimulatedFlightController:
    bank = FlightControllerBank.from_scenario(SCN.with_(fleet={"count": 3}), **kw)
    fc = bank[1]  # system id 2
    fc.teleport(100.0, 100.0, 80.0)
    return fc


def _sp(x: float, y: float, alt: float, target_system: int = 2, **kw: Any) -> pm.MAVLinkMessage:
    n, e, d = pm.ground_to_ned(x, y, alt)
    return pm.setpoint_local_ned(target_system, pm.COMP_AUTOPILOT, n, e, d, **kw)


def _types(msgs: list[pm.MAVLinkMessage]) -> list[str]:
    return [m.get_type() for m in msgs]


def test_flies_one_path_step_in_one_path_step() -> None:
    fc = _fc()
    assert fc.max_speed_m_s == pytest.approx(3.2)  # step_m / (slots_per_step * slot_s)
    fc.handle(_sp(108.0, 100.0, 80.0, vn_m_s=3.2), 0.0)
    assert fc.setpoint_count == 1 and fc.target_m == (108.0, 100.0, 80.0)
    for slot in range(1, 6):
        fc.advance(SCN.slot_s)
        x = fc.position_m[0]
        if slot < 5:
            assert x == pytest.approx(100.0 + 1.6 * slot) and x < 108.0  # 3.2 m/s, not there yet
            assert fc.velocity_m_s == pytest.approx((3.2, 0.0, 0.0))
    assert fc.position_m == (108.0, 100.0, 80.0)  # arrives at 2.5 s exactly
    fc.advance(0.5)
    assert fc.position_m == (108.0, 100.0, 80.0) and fc.velocity_m_s == (0.0, 0.0, 0.0)


def test_diagonal_step_and_no_overshoot() -> None:
    fc = _fc()
    d = 8.0 / math.sqrt(2.0)
    fc.handle(_sp(100.0 + d, 100.0 + d, 80.0), 0.0)
    fc.advance(2.0)
    assert math.dist(fc.position_m[:2], (100.0, 100.0)) == pytest.approx(6.4)
    fc.advance(0.5)
    assert fc.position_m == pytest.approx((100.0 + d, 100.0 + d, 80.0), abs=1e-12)
    fc.handle(_sp(300.0, 100.0, 80.0), 0.0)
    fc.advance(1e6)  # one huge step lands on the target, never past it
    assert fc.position_m == (300.0, 100.0, 80.0)


def test_vertical_speed() -> None:
    fc = _fc()
    fc.handle(_sp(100.0, 100.0, 90.0), 0.0)
    fc.advance(1.0)
    assert fc.position_m == pytest.approx((100.0, 100.0, 82.0)) and fc.velocity_m_s[2] == pytest.approx(-2.0)
    fc.advance(10.0)
    assert fc.position_m == (100.0, 100.0, 90.0)


@pytest.mark.parametrize(("kw", "reason"), [
    ({"x": math.nan}, "non_finite"),
    ({"y": math.inf}, "non_finite"),
    ({"vn_m_s": math.nan}, "non_finite"),
    ({"x": 700.0}, "out_of_area"),
    ({"y": -5.0}, "out_of_area"),
    ({"alt": 600.0}, "altitude"),
    ({"alt": -1.0}, "altitude"),
    ({"frame": mavlink2.MAV_FRAME_BODY_NED}, "frame"),
    ({"type_mask": pm.TYPE_MASK_POSITION_VELOCITY | 0b111}, "type_mask"),
])
def test_bad_setpoints_are_rejected_counted_and_the_vehicle_holds(kw: dict[str, Any], reason: str) -> None:
    fc = _fc()
    fc.handle(_sp(150.0, 100.0, 80.0), 0.0)
    fc.advance(1.0)
    here = fc.position_m
    args = {"x": 150.0, "y": 100.0, "alt": 80.0}
    extra = {k: v for k, v in kw.items() if k not in args}
    args.update({k: v for k, v in kw.items() if k in args})
    fc.handle(_sp(args["x"], args["y"], args["alt"], **extra), 1.0)
    assert fc.rejected == {reason: 1} and fc.setpoint_count == 1
    assert fc.target_m == here
    fc.advance(1.0)
    assert fc.position_m == here  # holding


def test_nan_velocity_is_fine_when_velocity_is_ignored() -> None:
    fc = _fc()
    fc.handle(_sp(110.0, 100.0, 80.0, vn_m_s=math.nan, type_mask=pm.TYPE_MASK_POSITION), 0.0)
    assert fc.rejected == {} and fc.setpoint_count == 1


def test_tolerance_band_is_clipped_into_the_area() -> None:
    fc = _fc()
    fc.handle(_sp(600.5, -0.5, 80.0), 0.0)
    assert fc.rejected == {} and fc.target_m == (600.0, 0.0, 80.0)
    fc.handle(_sp(601.5, 0.0, 80.0), 0.0)
    assert fc.rejected == {"out_of_area": 1}


def test_other_target_system_is_ignored() -> None:
    fc = _fc()
    fc.handle(_sp(120.0, 100.0, 80.0, target_system=3), 0.0)
    fc.handle(pm.setpoint_local_ned(2, 99, 120.0, 100.0, -80.0), 0.0)  # another component of ours
    assert fc.setpoint_count == 0 and fc.ignored_other_target == 2 and fc.rejected == {}
    fc.advance(1.0)
    assert fc.position_m == (100.0, 100.0, 80.0)
    fc.handle(pm.setpoint_local_ned(2, 0, 120.0, 100.0, -80.0), 0.0)  # component 0 = broadcast
    assert fc.setpoint_count == 1


def test_hold_when_the_agent_is_gone() -> None:
    fc = _fc()
    fc.handle(_sp(200.0, 100.0, 80.0), 0.0)
    fc.advance(1.0)
    fc.hold()
    fc.advance(5.0)
    assert fc.position_m == pytest.approx((103.2, 100.0, 80.0))


def test_optional_setpoint_timeout_holds() -> None:
    fc = _fc(setpoint_timeout_s=1.0)
    fc.handle(_sp(200.0, 100.0, 80.0), 0.0)
    fc.advance(0.5, now_s=0.5)
    fc.advance(1.0, now_s=1.5)  # stream quiet for 1.5 s > 1 s: hold before flying on
    assert fc.timeouts == 1 and fc.position_m == pytest.approx((101.6, 100.0, 80.0))


def test_telemetry_contents() -> None:
    fc = _fc()
    fc.set_queue_bits(123456.0)
    fc.set_urgency(3.5)
    fc.handle(_sp(108.0, 100.0, 80.0, vn_m_s=3.2), 0.0)
    fc.advance(0.5)
    msgs = fc.telemetry(0.5)
    assert _types(msgs) == ["HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "POSITION_TARGET_LOCAL_NED",
                            "SYS_STATUS", "BATTERY_STATUS", "NAMED_VALUE_FLOAT", "NAMED_VALUE_FLOAT"]
    hb = pm.parse_heartbeat(msgs[0])
    assert hb is not None and hb.armed and hb.guided and hb.mav_type == mavlink2.MAV_TYPE_QUADROTOR
    lp = pm.parse_local_position(msgs[1])
    assert lp is not None and lp.ground_m == pytest.approx((101.6, 100.0, 80.0)) and lp.time_boot_ms == 500
    assert (lp.vn_m_s, lp.ve_m_s) == pytest.approx((3.2, 0.0))
    gp = pm.parse_global_position(msgs[2])
    lat, lon, _ = pm.ned_to_geodetic(fc.origin, 101.6, 100.0, -80.0)
    assert gp is not None and gp.relative_alt_m == 80.0
    assert (gp.lat_deg, gp.lon_deg) == pytest.approx((lat, lon), abs=1e-7)
    assert gp.heading_deg == 0.0  # flying north
    echo = pm.parse_setpoint(msgs[3])
    assert echo is not None and (echo.north_m, echo.east_m, echo.down_m, echo.vn_m_s) == pytest.approx(
        (108.0, 100.0, -80.0, 3.2))
    assert [pm.parse_named_value(m) for m in msgs[6:]] == [pm.NamedValue(500, "queue_bits", 123456.0),
                                                          pm.NamedValue(500, "urgency", 3.5)]
    for m in msgs:  # every message packs
        pm.encode(fc.mav, m)


def test_due_telemetry_follows_the_rates() -> None:
    fc = _fc(rates=TelemetryRates(heartbeat_hz=1.0, position_hz=5.0, status_hz=1.0, named_value_hz=2.0, home_hz=0))
    first = _types(fc.due_telemetry(0.0))
    assert first.count("HEARTBEAT") == 1 and "SYS_STATUS" in first and "HOME_POSITION" not in first
    assert fc.due_telemetry(0.1) == []
    assert _types(fc.due_telemetry(0.2)) == ["LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "POSITION_TARGET_LOCAL_NED"]
    counts: dict[str, int] = {}
    for i in range(1, 101):  # 10 s at 10 Hz
        for t in _types(fc.due_telemetry(0.2 + 0.1 * i)):
            counts[t] = counts.get(t, 0) + 1
    assert counts["HEARTBEAT"] == 10 and counts["LOCAL_POSITION_NED"] == 50 and counts["NAMED_VALUE_FLOAT"] == 20
    assert fc.telemetry_bytes(100.0)[0] == 0xFD


def test_battery_and_sys_status_reflect_edge_power() -> None:
    fc = _fc(battery=BatteryModel(capacity_wh=355.2, voltage_v=22.2))
    fc.set_edge_power(85.0)  # max processing load: kappa f_max^3 + P_max = 80 + 5 W
    assert fc.battery_current_a == pytest.approx(85.0 / 22.2)
    fc.advance(3600.0)  # one hour
    sys_status = pm.parse_power(fc.telemetry(3600.0)[4])
    battery = pm.parse_power(fc.telemetry(3600.0)[5])
    assert sys_status is not None and battery is not None
    assert sys_status.voltage_v == 22.2 and sys_status.current_a == pytest.approx(3.83)  # cA resolution
    assert sys_status.remaining_pct == battery.remaining_pct == round(100 * (355.2 - 85.0) / 355.2) == 76
    assert battery.consumed_mah == pytest.approx(85.0 / 22.2 * 1000.0, abs=1.0)  # 3829 mAh
    assert battery.energy_consumed_j == pytest.approx(85.0 * 3600.0, abs=100.0)  # hJ resolution
    assert battery.time_remaining_s == pytest.approx((355.2 - 85.0) * 3600.0 / 85.0, abs=1.0)
    fc.set_edge_power(0.0)
    idle = pm.parse_power(fc.telemetry(3600.0)[4])
    assert idle is not None and idle.current_a == 0.0
    fc.set_edge_power(1e6)
    fc.advance(1e6)  # drained: nothing more to draw
    assert fc.battery_pct == 0 and fc.energy_j == 0.0 and fc.battery_current_a == 0.0


def test_commands_are_acked() -> None:
    fc = _fc()
    replies = fc.handle(pm.arm_command(2, False), 0.0)
    assert _types(replies) == ["COMMAND_ACK"] and replies[0].result == mavlink2.MAV_RESULT_ACCEPTED
    hb = pm.parse_heartbeat(fc.heartbeat())
    assert hb is not None and not hb.armed and hb.system_status == mavlink2.MAV_STATE_STANDBY
    fc.handle(_sp(120.0, 100.0, 80.0), 0.0)
    assert fc.rejected == {"disarmed": 1}
    fc.handle(pm.set_mode_command(2, 4), 0.0)
    fc.handle(pm.arm_command(2, True), 0.0)
    fc.handle(_sp(120.0, 100.0, 80.0), 0.0)
    assert fc.armed and fc.setpoint_count == 1
    req = fc.handle(pm.command_long(2, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, [mavlink2.MAVLINK_MSG_ID_HOME_POSITION]), 0)
    assert _types(req) == ["COMMAND_ACK", "HOME_POSITION"]
    unsupported = fc.handle(pm.command_long(2, 1, mavlink2.MAV_CMD_NAV_LAND), 0.0)
    assert unsupported[0].result == mavlink2.MAV_RESULT_UNSUPPORTED
    assert fc.handle(pm.arm_command(3, False), 0.0) == [] and fc.armed  # someone else's


def test_bank() -> None:
    bank = FlightControllerBank.from_scenario(SCN)
    assert len(bank) == 9 and [fc.system_id for fc in bank] == list(range(1, 10))
    xy = np.array([[10.0 * i, 5.0 * i] for i in range(9)])
    bank.teleport(xy, 87.8)
    assert bank.positions_m() == pytest.approx(np.column_stack([xy, np.full(9, 87.8)]))
    bank.set_edge_power(np.arange(9.0))
    bank.set_queue_bits(np.arange(9.0) * 1000)
    assert bank[4].edge_power_w == 4.0 and bank.by_system_id(5) is bank[4] and bank.by_system_id(10) is None
    assert bank[4].queue_bits == 4000.0
    bank[2].handle(pm.setpoint_local_ned(3, 1, 28.0, 10.0, -87.8), 0.0)
    bank.advance(2.5)
    assert bank.positions_m()[2] == pytest.approx([28.0, 10.0, 87.8])
    bank.hold(2)
    with pytest.raises(ValueError):
        FlightControllerBank([SimulatedFlightController(2)])


# ---- signing ---------------------------------------------------------------------------------

KEY = bytes(range(1, 33))


def _agent(key: bytes | None) -> pm.mavlink2.MAVLink:
    mav = pm.new_mavlink(2, pm.COMP_COMPANION)
    if key is not None:
        pm.enable_signing(mav, key, link_id=1)
    return mav


def test_signing_accepts_only_correctly_signed_setpoints() -> None:
    fc = _fc(signing_key=KEY)
    unsigned = fc.receive_bytes(pm.encode(_agent(None), _sp(120.0, 100.0, 80.0)), 0.0)
    wrong = fc.receive_bytes(pm.encode(_agent(bytes(32)), _sp(120.0, 100.0, 80.0)), 0.0)
    assert unsigned.accepted == wrong.accepted == 0
    assert fc.rejected == {"signature": 2} and fc.setpoint_count == 0 and fc.target_m == (100.0, 100.0, 80.0)
    good = fc.receive_bytes(pm.encode(_agent(KEY), _sp(120.0, 100.0, 80.0)), 0.0)
    assert good.accepted == 1 and fc.setpoint_count == 1 and fc.target_m == (120.0, 100.0, 80.0)
    # Replies and telemetry are signed too.
    acks = fc.receive_bytes(pm.encode(_agent(KEY), pm.arm_command(2, True)), 0.0).replies
    assert len(acks) == 1 and acks[0][2] & mavlink2.MAVLINK_IFLAG_SIGNED
    rx = pm.new_mavlink(2, pm.COMP_COMPANION)
    pm.enable_signing(rx, KEY)
    dec = pm.decode(rx, fc.telemetry_bytes(1.0, due_only=False))
    assert dec.rejected_signature == 0 and len(dec.messages) == 7 and all(pm.is_signed(m) for m in dec.messages)


def test_unsigned_controller_takes_plain_bytes_and_counts_garbage() -> None:
    fc = _fc()
    assert fc.receive_bytes(pm.encode(_agent(None), _sp(120.0, 100.0, 80.0)), 0.0).accepted == 1
    assert fc.receive_bytes(b"\xfd\x20garbage-garbage", 0.0).accepted == 0
    assert fc.bad_packets >= 1 and fc.setpoint_count == 1


def test_ground_station_parameter_and_mission_fetch_is_answered() -> None:
    fc = _fc()
    gcs = pm.new_mavlink(pm.GCS_SYSTEM_ID, 190)
    sysid = fc.system_id

    def ask(msg: pm.MAVLinkMessage) -> list[pm.MAVLinkMessage]:
        return [m for data in fc.receive_bytes(pm.encode(gcs, msg), 0.0).replies
                for m in pm.decode(pm.new_mavlink(1, 1), data).messages]

    (pv,) = ask(pm.mavlink2.MAVLink_param_request_list_message(sysid, 0))
    assert pm.msg_type(pv) == "PARAM_VALUE" and pv.param_count == 1 and pv.param_value == float(sysid)
    (pv,) = ask(pm.mavlink2.MAVLink_param_request_read_message(sysid, 1, b"SYSID_THISMAV", -1))
    assert pv.param_index == 0
    assert ask(pm.mavlink2.MAVLink_param_request_read_message(sysid, 1, b"NO_SUCH_PARAM", -1)) == []
    (mc,) = ask(pm.mavlink2.MAVLink_mission_request_list_message(sysid, 0))
    assert pm.msg_type(mc) == "MISSION_COUNT" and mc.count == 0 and mc.target_system == pm.GCS_SYSTEM_ID
    assert ask(pm.mavlink2.MAVLink_param_request_list_message(sysid + 1, 0)) == []  # another vehicle's
    assert fc.ignored_other_target == 1
