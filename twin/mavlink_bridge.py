"""The twin's side of its simulated flight controllers: fly each UAV's setpoints, report where it is.

`TwinMavlink` couples the twin's slot loop to a `MavlinkEndpoint` (the UDP shell): the agents'
setpoints fly the controllers, and at each path step the twin reads back where every vehicle is.
"""


from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.config import Scenario
from protocol import mavlink as pm
from twin.flight_controller import FlightControllerBank
from twin.mavlink_endpoint import MavlinkEndpoint, parse_udp_address, parse_vehicle_ports


@dataclass(frozen=True)
class TwinMavlinkOptions:
    """The twin service's MAVLink side (CLI `uavmec twin --mavlink ... --gcs ... --mavlink-key ...`)."""

    listen: str | None = None
    """where the vehicles listen: `udp:HOST:BASE` (vehicle k on BASE + k) or `udp:HOST:P1,...,PK`; None
    with `gcs` set: ephemeral loopback ports."""
    gcs: str | None = None
    """`udpout:HOST:PORT` of a ground station that gets every vehicle's MAVLink."""
    key_file: Path | None = None
    """MAVLink 2 signing key file (32 raw bytes or 64 hex characters): sign telemetry, verify setpoints."""
    setpoint_wait_s: float = 5.0
    """lock-step: how long (wall) the twin waits for an agent's setpoint after its AgentAction arrived."""

    @property
    def enabled(self) -> bool:
        return self.listen is not None or self.gcs is not None


TARGET_TOLERANCE_M = 1e-3
"""A flight controller flies "the action's waypoint" when its target is within this of it (the wire is float32)."""


class TwinMavlink:
    """The twin's K simulated flight controllers on UDP, flown on the twin's clock (simulated seconds).

    Lock-step: the twin calls `await_targets` once per path step (every agent on MAVLink has sent the
    setpoint of its action) and `slot_done` after each slot (fly one slot, stream telemetry stamped
    with the simulated time). Real time: `tick(now_s)` between slots. The world itself still moves by
    the kinematics waypoints of the actions (so the run stays identical to `uavmec sim`); the
    controllers fly the setpoints the agents sent, and `off_target` counts the path steps where the two
    disagreed (a late, lost or rejected setpoint).
    """

    def __init__(self, scn: Scenario, opts: TwinMavlinkOptions, xy_m: np.ndarray, alt_m: np.ndarray) -> None:
        key = pm.load_key(opts.key_file) if opts.key_file is not None else None
        vp = parse_vehicle_ports(opts.listen or "udp:127.0.0.1:0", scn.fleet.count)
        self.opts = opts
        self.signed = key is not None
        self.bank = FlightControllerBank.from_scenario(scn, signing_key=key)
        self.bank.teleport(xy_m, alt_m)
        self.endpoint = MavlinkEndpoint(self.bank, host=vp.host, base_port=vp.base_port, ports=vp.ports,
                                        gcs=parse_udp_address(opts.gcs) if opts.gcs else None, signing_key=key)
        self.now_s = 0.0
        self.late_setpoints = 0
        """path steps where an agent on MAVLink had not sent its setpoint within `setpoint_wait_s`."""
        self.off_target = 0
        """(path step, vehicle) pairs whose controller was not flying to the action's waypoint."""

    @property
    def ports(self) -> dict[int, int]:
        return self.endpoint.ports

    def poll(self, timeout_s: float = 0.0) -> int:
        """Take every waiting datagram (setpoints, heartbeats, GCS commands)."""
        return self.endpoint.poll(self.now_s, timeout_s)

    def advance_to(self, now_s: float) -> None:
        """Fly every vehicle up to simulated time `now_s`."""
        if now_s > self.now_s:
            self.bank.advance(now_s - self.now_s, now_s)
            self.now_s = now_s

    def tick(self, now_s: float) -> None:
        """Real time: take datagrams, fly to `now_s`, stream what is due."""
        self.poll()
        self.advance_to(now_s)
        self.endpoint.send_telemetry(self.now_s)

    def slot_done(self, end_s: float, urgency: float) -> None:
        """Lock-step: one slot ran up to `end_s`: fly there, stream its telemetry."""
        self.poll()
        self.advance_to(end_s)
        self.bank.set_urgency(urgency)
        self.endpoint.send_telemetry(self.now_s)

    def on_agent(self, i: int, power_w: float, queue_bits: float) -> None:
        """UAV i's latest edge power P_k (W, drains the battery) and queue Q_k (bits), for the telemetry."""
        fc = self.bank[i]
        fc.set_edge_power(power_w)
        fc.set_queue_bits(queue_bits)

    def on_mavlink(self, i: int) -> bool:
        """Whether UAV i's agent flies by MAVLink (its companion heartbeat or a setpoint has been heard)."""
        fc = self.bank[i]
        return fc.last_companion_heartbeat_s is not None or fc.setpoint_count > 0

    def on_target(self, i: int, x_m: float, y_m: float, alt_m: float) -> bool:
        t = self.bank[i].target_m
        return t is not None and (abs(t[0] - x_m) <= TARGET_TOLERANCE_M and abs(t[1] - y_m) <= TARGET_TOLERANCE_M
                                  and abs(t[2] - alt_m) <= TARGET_TOLERANCE_M)

    def await_targets(self, ids: Sequence[int], xy_m: np.ndarray, alt_m: np.ndarray,
                      timeout_s: float | None = None) -> list[int]:
        """Lock-step: wait until every UAV of `ids` whose agent is on MAVLink flies to its waypoint.

        xy_m (K, 2) and alt_m (K,) are the path step's waypoints. Returns the UAVs still off target
        after the wait (counted in `late_setpoints` and `off_target`).
        """
        wait = self.opts.setpoint_wait_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + wait

        def missing() -> list[int]:
            return [i for i in ids if self.on_mavlink(i)
                    and not self.on_target(i, float(xy_m[i, 0]), float(xy_m[i, 1]), float(alt_m[i]))]

        self.poll()
        left = missing()
        while left:
            rest = deadline - time.monotonic()
            if rest <= 0:
                break
            self.poll(min(rest, 0.05))
            left = missing()
        if left:
            self.late_setpoints += 1
            self.off_target += len(left)
        return left

    def hold(self, i: int) -> None:
        self.bank.hold(i)

    def fly_step(self, live: Sequence[int], xy_m: np.ndarray, alt_m: np.ndarray, *, wait: bool) -> list[int]:
        """A path step's waypoints xy_m (K, 2), alt_m (K,): what the controllers must fly.

        UAVs not in `live` (their agent is gone) hold; live UAVs whose agent does not fly by MAVLink are
        flown there by the twin itself (so a ground station still sees the run); with `wait` (lock-step)
        the twin waits for the setpoints of the agents that do. Returns the UAVs still off target.
        """
        alive = set(live)
        for i in range(len(self.bank)):
            if i not in alive:
                self.hold(i)
        self.poll()
        for i in alive:
            if not self.on_mavlink(i):
                self.bank[i].fly_to(float(xy_m[i, 0]), float(xy_m[i, 1]), float(alt_m[i]))
        return self.await_targets(sorted(alive), xy_m, alt_m) if wait else []

    def rejected(self) -> dict[str, int]:
        """Rejected setpoints (and packets failing the signature check) by reason, over all vehicles."""
        out: dict[str, int] = {}
        for fc in self.bank:
            for reason, n in fc.rejected.items():
                out[reason] = out.get(reason, 0) + n
        return out

    def refused(self) -> dict[str, int]:
        """Refused MAVLink input by kind, for the twin's Health `rejected` (and so the run summary's
        rejected_inputs): mavlink_<reason> per setpoint rejection reason (signature, non_finite,
        out_of_area, altitude, frame, type_mask, disarmed), mavlink_other_target for a vehicle's port
        receiving another system's setpoint or command, mavlink_malformed for garbage."""
        out = {f"mavlink_{r}": n for r, n in self.rejected().items() if n}
        other = sum(fc.ignored_other_target for fc in self.bank)
        if other:
            out["mavlink_other_target"] = other
        if self.endpoint.bad_packets:
            out["mavlink_malformed"] = self.endpoint.bad_packets
        return out

    def counters(self) -> dict[str, int]:
        """For the twin's Health: setpoints taken and rejected (by reason), ignored, bad, late."""
        c = {"mavlink_setpoints": sum(fc.setpoint_count for fc in self.bank),
             "mavlink_ignored_other_target": sum(fc.ignored_other_target for fc in self.bank),
             "mavlink_bad_packets": self.endpoint.bad_packets, "mavlink_send_errors": self.endpoint.send_errors,
             "mavlink_late_setpoints": self.late_setpoints, "mavlink_off_target": self.off_target,
             "mavlink_datagrams_in": self.endpoint.datagrams_in, "mavlink_datagrams_out": self.endpoint.datagrams_out}
        c.update({f"mavlink_rejected_{r}": n for r, n in sorted(self.rejected().items())})
        return c

    def close(self) -> None:
        self.endpoint.close()
