"""`uavmec agent --id k`: one UAV's companion computer in the distributed runtime.

Holds the UAV's edge queue and its random streams. Each path step: its square's sensor data ->
observation -> (its previous experience to the cloud) -> action with the shared network (lock-step:
the weights PolicyReady names) -> AgentAction. Each slot: the bits it collected and the cloud's
allocation -> serve the queue -> AgentTelemetry. Without an allocation in time it applies the safe
rule: edge processing at the closed-form f* of its own queue (the Lyapunov optimum with no band
granted), no offloading; it never loses a bit.

The cloud's crash and restart: an agent watches the cloud's liveliness token. While the cloud is
gone it waits for nothing from it: it acts on the last weights it holds and serves every slot by
the safe rule. Lock-step: a path step is served by the cloud iff its PolicyReady came
(`attached`); a cloud that is back is waited for at most REJOIN_WAIT_S per path step until it
answers again (it rejoins at the path step after the first slot it sees).

With a flight controller (`--fc ADDRESS`, `AgentMavlinkOptions`) the agent is also the UAV's MAVLink
companion computer (system id k + 1, component 191): at each path step it sends its action's waypoint
as SET_POSITION_TARGET_LOCAL_NED (local NED: x north, y east, z down = minus the optimal altitude of
the region under the waypoint) before it announces the action, and a background thread re-sends it
at 4 Hz with its own HEARTBEAT at 1 Hz while reading the controller's telemetry. The waypoint is
planned from the twin's shared picture of the UAV positions (the square, which is what makes lock-step
runs identical to `uavmec sim`); the controller's LOCAL_POSITION_NED is checked against it at every
path step (`fc_position_off` counts steps where they differ by more than 1 m).

A real autopilot (`--bring-up`, implied by a `tcp:` address) is brought up before the agent joins the run
(`agents.autopilot`: heartbeat, streams, EKF origin at the area's georeference, guided, arm, takeoff to
its region's altitude, the path speed); at the run's end it lands and disarms. A vehicle that stops
flying guided (link lost, mode changed by someone else, failsafe, not ArduPilot or PX4) is held: the agent
sends it nothing more and leaves the run at the next slot like a crashed agent (its UAV covers
nothing; the twin keeps its queue), having logged why once. One that refuses to arm or take off longer
than the bring-up's timeouts fails the agent with the autopilot's reason. Every slot the agent relays
where its vehicle is (UavPose, area frame), in lock-step once the slot has ended on the vehicle's clock:
a twin that follows the vehicles (`twin --fleet-from-autopilots`) places its UAV there.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from agents.autopilot import AutopilotSupervisor, BringUpOptions, Phase
from agents.coverage import CoverageActor
from agents.mavlink_link import FlightControllerLink
from agents.pilot import Choice, agent_streams, decide, observation_of
from core.choices import PolicyName
from core.config import Scenario
from core.edge import serve
from core.kinematics import HOVER, waypoints
from core.lyapunov import optimal_frequency
from core.qnet import RAW_FORMAT, ActingNet, Policy, param_shapes
from core.reward import path_step_reward
from core.streams import Stream, rng
from core.terrain import TerrainMap, altitude_at, make_terrain
from protocol import mavlink as pm
from protocol.codec import ProtocolError, decode, decode_weights
from protocol.keys import Topic, agent_service
from protocol.messages import (
    AgentAction,
    AgentTelemetry,
    Allocation,
    Collection,
    Experience,
    PolicyReady,
    QueueHandover,
    RunMeta,
    SensorSquare,
    UavPose,
    pack_array,
)
from runtime.bus import Bus
from runtime.mailbox import Mailbox
from runtime.service import ServiceError, ServiceOptions, fetch_meta, publish_health, scenario_of, with_local_model

log = logging.getLogger("uavmec.agent")
POSITION_CHECK_M = 1.0
"""A path step whose flight-controller position is farther than this from the twin's is counted."""
REJOIN_WAIT_S = 5.0
"""Lock-step: how long a path step waits for the PolicyReady of a cloud that has just come back."""


@dataclass(frozen=True)
class AgentMavlinkOptions:
    """The agent's MAVLink link (CLI `uavmec agent --fc ADDRESS --mavlink-key FILE`)."""

    fc: str | None = None
    """the flight controller: `udpout:HOST:PORT` (the twin's vehicle port, a SITL or a real autopilot's
    udpin) or `udpin:HOST:PORT` (listen; answer the autopilot that sends there)."""
    key_file: Path | None = None
    """MAVLink 2 signing key file: sign setpoints, verify telemetry."""
    setpoint_rate_hz: float = 4.0
    """re-sending rate of the active setpoint between path steps (>= 2 Hz)."""
    bring_up: bool = False
    """the controller is a real autopilot (ArduPilot, PX4): bring it up and land it (always for tcp:)."""
    bring_up_options: BringUpOptions | None = None

    @property
    def brings_up(self) -> bool:
        return self.bring_up or (self.fc is not None and self.fc.startswith("tcp:"))


def terrain_of(scn: Scenario) -> TerrainMap:
    """The run's terrain regions, drawn exactly as the twin draws them (same seed and stream)."""
    return make_terrain(scn.terrain, scn.area, scn.fleet.coverage_radius_m, rng(scn.seed, Stream.TERRAIN))


class Pending(NamedTuple):
    """The path step whose experience waits for its reward and next observation."""

    step: int
    obs: np.ndarray
    action: int


class Sensed(NamedTuple):
    """What a square gives an agent at a path step."""

    step: int
    square: np.ndarray
    obs: np.ndarray | None
    uav_xy: np.ndarray


class Agent:
    """Agent k's state and loop."""

    def __init__(self, uav_id: int, scn: Scenario, meta: RunMeta, opts: ServiceOptions, bus: Bus,
                 link: FlightControllerLink | None = None, autopilot: AutopilotSupervisor | None = None) -> None:
        if not 0 <= uav_id < scn.fleet.count:
            raise ValueError(f"agent id {uav_id} is outside this run's UAVs 0..{scn.fleet.count - 1}")
        self.uav_id, self.scn, self.meta, self.opts, self.bus = uav_id, scn, meta, opts, bus
        self.keys = bus.keys
        self.mail = Mailbox(bus, {Topic.SQUARE: "step",
                                  Topic.COLLECT: "slot",
                                  Topic.ALLOC: "slot",
                                  # lock-step only: in real time the agent acts on the newest weights heard
                                  **({} if opts.realtime else {Topic.POLICY: "step"}),
                                  Topic.DONE: None,
                                  **({Topic.PLANNER_VIEW: "step"} if meta.policy == "learned" else {})},
                         scn.fleet.count)
        self.streams = [agent_streams(scn.seed, uav_id)]
        self.policy: PolicyName = meta.policy
        self.net = None
        if meta.policy == "dqn":  # zero weights until the cloud's arrive (it acts only after they do)
            zeros = {n: np.zeros(shape, dtype=np.float32) for n, shape in param_shapes(scn.learning.grid).items()}
            self.net = Policy(scn.learning, scn.fleet.slots_per_step, ActingNet(zeros, scn.learning.grid), -1)
        self.coverage = CoverageActor(uav_id, scn, meta) if meta.policy in ("learned", "coordinated") else None
        self.follows_weights = self.net is not None or (meta.policy == "learned" and meta.learn)
        """the cloud trains this run's network: act on the weights it broadcasts."""
        self.weights_version = -1
        self.queue = np.zeros(1, dtype=np.int64)
        self.last_alloc: Allocation | None = None
        self.fallbacks = 0
        self.attached = True
        """lock-step: the cloud serves this path step's slots (its PolicyReady came)."""
        self.pending: Pending | None = None
        self.cache: Sensed | None = None
        self.step_bits: dict[int, int] = {}
        self.step_seen: dict[int, int] = {}
        self.mail.on_message = self.on_message
        self.action = HOVER
        self.link = link
        self.autopilot = autopilot
        self.terrain = terrain_of(scn) if link is not None else None
        self.fc_position_off = 0
        self.fc_position_error_m = 0.0
        """largest horizontal distance seen between the controller's position and the twin's, m."""
        self.step_end_s: float | None = None
        """a real autopilot: when the path step being flown ends on the vehicle's clock."""
        self.step_start_s: float | None = None
        """a real autopilot: when the path step being flown began on the vehicle's clock."""
        self.planned: np.ndarray | None = None
        """the waypoint of the path step being flown."""
        self.step_errors_m: list[float] = []
        """a real autopilot: each path step's end position's horizontal distance from its waypoint, m."""

    # -- weights ---------------------------------------------------------------------------------
    def adopt_weights(self) -> None:
        w = self.mail.weights
        if not self.follows_weights or w is None or w.header.version <= self.weights_version:
            return
        if self.coverage is not None:
            refused = self.coverage.adopt(w.payload, w.header.format, w.header.version)
            if refused is not None:
                self.bus.reject("schema" if "format" in refused else "range", refused)
                return
            self.weights_version = w.header.version
            return
        assert self.net is not None
        if w.header.format != RAW_FORMAT:
            self.bus.reject("schema", f"weights format {w.header.format!r}")
            return
        try:
            self.net.load_payload(w.payload, w.header.version)
        except ValueError as err:
            self.bus.reject("range", f"weights: {err}")
            return
        self.weights_version = w.header.version

    def fetch_weights(self) -> None:
        """Ask the cloud for its current weights (a late joiner or a restart)."""
        for reply in self.bus.session.get(self.keys.weights, timeout=2.0):
            if reply.ok is None:
                continue
            try:
                header, payload = decode_weights(reply.ok.payload.to_bytes())
            except ProtocolError as err:
                self.bus.reject(err.kind, f"weights query: {err}")
                continue
            if self.mail.weights is None or header.version > self.mail.weights.header.version:
                from runtime.mailbox import Weights

                self.mail.weights = Weights(header, payload)
        self.adopt_weights()

    # -- one path step ---------------------------------------------------------------------------
    def wait_for(self, ready: Any, what: str, timeout_s: float) -> bool:
        ok: bool = self.mail.wait(ready, timeout_s)
        if not ok:
            log.warning("agent %d: no %s within %.1f s", self.uav_id, what, timeout_s)
        return ok

    def steps_slots(self, step: int) -> int:
        sps = self.scn.fleet.slots_per_step
        return max(0, min(sps, self.meta.slots - step * sps))

    def on_message(self, topic: str, msg: Any) -> None:
        """Runs as messages are filed: count the step's collected bits, send an experience early."""
        if topic == Topic.COLLECT and msg.uav_id == self.uav_id:
            step = msg.slot // self.scn.fleet.slots_per_step
            self.step_bits[step] = self.step_bits.get(step, 0) + msg.collected_bits
            self.step_seen[step] = self.step_seen.get(step, 0) + 1
        if topic in (Topic.COLLECT, Topic.SQUARE):
            self.try_experience()

    def sensed(self, step: int) -> Sensed | None:
        """The observation of step `step`, from its square (computed once)."""
        if self.cache is not None and self.cache.step == step:
            return self.cache
        sq: SensorSquare | None = self.mail.get(Topic.SQUARE, step, self.uav_id)
        if sq is None:
            return None
        uav_xy = np.column_stack([sq.uav_x_m, sq.uav_y_m])
        square = sq.phi()[None]
        obs = observation_of(square, uav_xy, np.array([self.uav_id]), self.scn) if self.policy == "dqn" else None
        self.cache = Sensed(step, square, obs, uav_xy)
        return self.cache

    def try_experience(self) -> None:
        """Send (o, j, rew, o') of the pending step once its reward and o' are known.

        Both are known before this agent has served the step's slots (the reward is the bits the
        twin says it collected, o' comes from the next square), so the cloud can train meanwhile.
        """
        p = self.pending
        if p is None or self.step_seen.get(p.step, 0) < self.steps_slots(p.step):
            return
        nxt = self.sensed(p.step + 1)
        if nxt is None or nxt.obs is None:
            return
        reward = float(path_step_reward(self.step_bits.get(p.step, 0), self.scn.learning))
        self.bus.publish(self.keys.uav(self.uav_id, "experience"), Experience(
            step=p.step, uav_id=self.uav_id, action=p.action, reward=reward, grid=self.scn.learning.grid,
            obs=pack_array(p.obs, "<f4"), next_obs=pack_array(nxt.obs[0], "<f4")))
        log.debug("agent %d: experience of step %d sent", self.uav_id, p.step)
        self.pending = None

    def path_step(self, step: int) -> bool:
        """Observe, decide and announce (the previous experience went out when o(step) was known);
        False if the run ended."""
        first = step * self.scn.fleet.slots_per_step

        def observed() -> bool:  # the square, or (real time) the step's slots already under way without it
            return self.sensed(step) is not None or self.mail.get(Topic.COLLECT, first, self.uav_id) is not None

        if not self.wait_for(observed, f"square of step {step}", self._twin_timeout()):
            return Topic.DONE not in self.mail.latest  # the twin ended the run: stop; else go on waiting
        if self.sensed(step) is None:  # its square went out before we listened (a restart): hover this step
            log.warning("agent %d: no square of step %d, hovering through it", self.uav_id, step)
            self.action, self.pending = HOVER, None
            return True
        seen = self.sensed(step)
        assert seen is not None
        self.try_experience()
        if step * self.scn.fleet.slots_per_step >= self.meta.slots:
            return False  # the final square only closes the last experience
        self.follow_cloud(step)
        if self.follows_weights:
            self.adopt_weights()
        ids = np.array([self.uav_id])
        if self.coverage is not None:
            choice = self.coverage_choice(step, seen)
        else:
            choice = decide(self.policy, step, seen.square, seen.obs, seen.uav_xy, ids, self.scn, self.streams,
                            self.net, explore_on=self.meta.learn)
        self.action = int(choice.actions[0])
        # A real autopilot flies on from its plan: the twin may follow the vehicle (off the plan by its tracking
        # error), but a waypoint planned from there would fold that error into the next step's trajectory.
        here = self.planned[None] if self.autopilot is not None and self.planned is not None else seen.uav_xy[ids]
        target = waypoints(here, choice.actions, self.scn.fleet.step_m, self.scn.area)[0]
        if self.link is not None:
            self.fly(seen.uav_xy[self.uav_id], target)
        self.bus.publish(self.keys.uav(self.uav_id, "action"), AgentAction(
            step=step, uav_id=self.uav_id, action=self.action, target_x_m=float(target[0]), target_y_m=float(target[1]),
            epsilon=choice.epsilon, weights_version=max(self.weights_version, 0)))
        if choice.observation is not None and self.meta.learn:
            if self.pending is not None:
                log.debug("agent %d: experience of step %d still pending at step %d", self.uav_id, self.pending.step,
                          step)
            self.pending = Pending(step, choice.observation[0], self.action)
            self.try_experience()  # its reward and o' may be in already (the twin runs ahead)
        self.mail.done_with(Topic.SQUARE, step)
        if not self.opts.realtime:
            self.mail.done_with(Topic.POLICY, step)
        self.step_bits.pop(step - 1, None)
        self.step_seen.pop(step - 1, None)
        return True

    def coverage_choice(self, step: int, seen: Sensed) -> Choice:
        """The coordinated rule or the learned planner (agents.coverage): wait for what it reads besides the
        square (every UAV's square; the twin's PlannerView), decide, send the previous step's experience."""
        cov = self.coverage
        assert cov is not None
        k = self.scn.fleet.count
        if cov.learned:
            what, ready = "planner view", lambda: self.mail.get(Topic.PLANNER_VIEW, step) is not None
        else:
            what, ready = "every UAV's square", lambda: self.mail.have(Topic.SQUARE, step, list(range(k)))
        if not self.wait_for(ready, f"{what} of step {step}", self._twin_timeout()):
            log.warning("agent %d: no %s of step %d, hovering through it", self.uav_id, what, step)
            return Choice(np.array([HOVER]), None, 0.0)
        if not cov.learned:
            squares = np.stack([self.mail.get(Topic.SQUARE, step, j).phi() for j in range(k)])
            return Choice(np.array([cov.coordinated(squares, seen.uav_xy)]), None, 0.0)
        decision = cov.learned_choice(step, seen.square, seen.uav_xy, self.mail.get(Topic.PLANNER_VIEW, step))
        self.mail.done_with(Topic.PLANNER_VIEW, step)
        if decision.experience is not None:
            self.bus.publish(self.keys.uav(self.uav_id, Topic.PLANNER_EXPERIENCE), decision.experience)
        return Choice(np.array([decision.action]), None, cov.epsilon if self.meta.learn else 0.0)

    def cloud_live(self) -> bool:
        return "cloud" in self.bus.live()

    def follow_cloud(self, step: int) -> None:
        """Lock-step: wait for the cloud's PolicyReady of `step` and the weights it names (never for a
        cloud that is gone); whether it came decides who serves the step's slots (`attached`)."""
        if self.opts.realtime:
            return
        if self.cloud_live():
            wait = self._timeout() if self.attached else min(REJOIN_WAIT_S, self._timeout())
            self.wait_for(lambda: self.mail.get(Topic.POLICY, step) is not None or not self.cloud_live(),
                          f"policy of step {step}", wait)
        ready: PolicyReady | None = self.mail.get(Topic.POLICY, step)
        if self.attached != (ready is not None):
            log.warning("agent %d: %s at path step %d", self.uav_id,
                        "the cloud serves again" if ready is not None else "no cloud: safe allocation", step)
        self.attached = ready is not None
        if ready is not None and self.coverage is not None and ready.epsilon is not None:
            self.coverage.epsilon = ready.epsilon
        if ready is not None and self.follows_weights:
            self.wait_for(lambda: (self.mail.weights is not None
                                   and self.mail.weights.header.version >= ready.weights_version)
                          or not self.cloud_live(), f"weights v{ready.weights_version}", self._timeout())

    def fly(self, here: np.ndarray, target: np.ndarray) -> None:
        """Check the controller's position against the twin's, then send the waypoint (before AgentAction,
        so that a lock-step twin finds the setpoint there when the action arrives).

        With a real autopilot in a lock-step run the agent first waits for the previous path step's end on
        the vehicle's own clock (SITL's --speedup sets how fast that is): the twin waits for every action,
        so the simulated clock is held until each vehicle has flown its step."""
        assert self.link is not None and self.terrain is not None
        step_s = self.scn.fleet.slots_per_step * self.scn.slot_s
        if self.autopilot is not None and not self.opts.realtime and self.step_end_s is not None:
            end = self.step_end_s
            if not self.link.wait_for(lambda lk: (lk.autopilot_time_s() or 0.0) >= end or self.autopilot_stopped(),
                                      self.opts.answer_timeout_s, poll_s=0.002):
                log.warning("agent %d: the vehicle's clock did not reach the path step's end", self.uav_id)
        self.link.tick()
        pos = self.link.position_m
        if pos is not None:
            err = float(np.hypot(pos[0] - here[0], pos[1] - here[1]))
            self.fc_position_error_m = max(self.fc_position_error_m, err)
            if err > POSITION_CHECK_M and not self.opts.realtime:
                self.fc_position_off += 1
        alt = float(altitude_at(self.terrain, target[None])[0])
        self.link.goto(float(target[0]), float(target[1]), alt, duration_s=step_s)
        self.planned = target
        t = self.link.autopilot_time_s()
        self.step_start_s = None if t is None or self.autopilot is None else t
        self.step_end_s = None if self.step_start_s is None else self.step_start_s + step_s

    def report_pose(self, slot: int) -> None:
        """A real autopilot: relay where the vehicle is at the end of `slot` (lock-step: once the vehicle's own
        clock is there; real time: now), for a twin that follows the vehicles (twin.fleet)."""
        if self.autopilot is None or self.link is None or self.autopilot_stopped():
            return
        step_end = False
        if not self.opts.realtime and self.step_start_s is not None:
            first = slot - slot % self.scn.fleet.slots_per_step
            end = self.step_start_s + (slot - first + 1) * self.scn.slot_s
            step_end = slot - first + 1 == self.scn.fleet.slots_per_step
            if not self.link.wait_for(lambda lk: (lk.autopilot_time_s() or 0.0) >= end or self.autopilot_stopped(),
                                      self.opts.answer_timeout_s, poll_s=0.002):
                log.warning("agent %d: the vehicle's clock did not reach the end of slot %d", self.uav_id, slot)
        pos = self.link.position_m
        if pos is None or self.autopilot_stopped():
            return
        if step_end and self.planned is not None:  # the path step's end on the vehicle's clock: how far off
            self.step_errors_m.append(float(np.hypot(pos[0] - self.planned[0], pos[1] - self.planned[1])))
        lat, lon, _ = pm.ned_to_geodetic(pm.GeoOrigin.from_area(self.scn.area), pos[0], pos[1], 0.0)
        target = self.planned if self.planned is not None else np.array(pos[:2])
        self.bus.publish(self.keys.uav(self.uav_id, "pose"), UavPose(
            slot=slot, uav_id=self.uav_id, x_m=pos[0], y_m=pos[1], alt_m=max(0.0, pos[2]),
            target_x_m=float(target[0]), target_y_m=float(target[1]), lat_deg=lat, lon_deg=lon))

    def autopilot_stopped(self) -> bool:
        return self.autopilot is not None and self.autopilot.bringup.phase is not Phase.FLYING

    def vehicle_held(self) -> bool:
        """Whether a real autopilot stopped flying guided for us (logged once by its bring-up)."""
        ap = self.autopilot
        if ap is None or ap.bringup.phase not in (Phase.HOLDING, Phase.FAILED):
            return False
        log.warning("agent %d leaves the run like a crashed agent (its UAV covers nothing): %s", self.uav_id,
                    ap.bringup.reason)
        return True

    def counters(self, slot: int) -> dict[str, int]:
        c = {"slot": slot, "fallbacks": self.fallbacks}
        if self.link is not None:
            lk = self.link
            for kind, n in (("mavlink_signature", lk.rejected_signature), ("mavlink_malformed", lk.bad_packets)):
                if n:
                    self.bus.rejected[kind] = n  # into Health.rejected with the Zenoh refusals
            c.update({"mavlink_setpoints_sent": lk.setpoints_sent, "mavlink_messages_in": lk.messages_in,
                      "mavlink_bad_packets": lk.bad_packets, "mavlink_rejected_signature": lk.rejected_signature,
                      "mavlink_send_errors": lk.send_errors, "fc_position_off": self.fc_position_off,
                      "fc_position_error_mm": round(1000 * self.fc_position_error_m)})
            if self.step_errors_m:
                e = np.array(self.step_errors_m)
                c.update({"fc_step_errors": len(e), "fc_step_error_p50_mm": round(1000 * float(np.median(e))),
                          "fc_step_error_p95_mm": round(1000 * float(np.percentile(e, 95))),
                          "fc_step_error_max_mm": round(1000 * float(e.max()))})
        return c

    # -- one slot --------------------------------------------------------------------------------
    def serve_slot(self, slot: int) -> None:
        if not self.wait_for(lambda: self.mail.get(Topic.COLLECT, slot, self.uav_id) is not None,
                             f"collection of slot {slot}", self._twin_timeout()):
            return
        col: Collection = self.mail.take(Topic.COLLECT, slot, self.uav_id)
        if self.opts.realtime:
            budget = 0.8 * self.scn.slot_s / self.opts.speed
        else:
            budget = self._timeout() if self.attached else 0.0
        self.mail.wait(lambda: self.mail.get(Topic.ALLOC, slot) is not None or not self.cloud_live(), budget)
        alloc: Allocation | None = self.mail.get(Topic.ALLOC, slot)
        scn = self.scn
        if alloc is not None:
            self.last_alloc = alloc
            f, p, a, source = alloc.f_hz[self.uav_id], alloc.p_w[self.uav_id], alloc.share[self.uav_id], "cloud"
        else:  # the safe rule: process on board at f*(Q), offload nothing (no band was granted)
            self.fallbacks += 1
            n_uavs = scn.fleet.count  # w_k = 1/K, as the cloud weighs it
            f = float(optimal_frequency(self.queue.astype(float), scn.lyapunov.V, weights=np.array([1.0 / n_uavs]),
                                        compute=scn.compute, slot_s=scn.slot_s)[0])
            p, a, source = 0.0, 0.0, "fallback"
        step = serve(self.queue, np.array([col.collected_bits]), np.array([f]), np.array([p]), np.array([a]),
                     np.array([col.gain]), scn.compute, scn.radio, scn.slot_s)
        self.queue = step.queue_bits
        self.bus.publish(self.keys.uav(self.uav_id, "telemetry"), AgentTelemetry(
            slot=slot, uav_id=self.uav_id, queue_bits=int(self.queue[0]), collected_bits=col.collected_bits,
            processed_bits=int(step.processed_bits[0]), offloaded_bits=int(step.offloaded_bits[0]),
            power_w=float(step.power_w[0]), f_hz=f, p_w=p, share=a, action=self.action,
            weights_version=max(self.weights_version, 0), alloc_source=source,  # type: ignore[arg-type]
            rejected=dict(self.bus.rejected)))
        self.mail.done_with(Topic.COLLECT, slot)
        self.mail.done_with(Topic.ALLOC, slot)

    def _twin_timeout(self) -> float:
        """The twin's squares and collections always come (it is the clock, and never skips one): an
        agent that is behind, or joined before the run began, waits for them even in real time; a
        collection not served would lose its bits."""
        return self.opts.answer_timeout_s if not self.opts.realtime else self.opts.join_timeout_s

    def _timeout(self) -> float:
        return self.opts.answer_timeout_s if not self.opts.realtime else 5.0 * self.scn.slot_s / self.opts.speed + 1.0

    def take_handover(self) -> int:
        """Ask the twin for this UAV's queue and first slot: 0 and 0 in a fresh run; for an agent that
        restarts, the queue its predecessor held and the next slot (no bit is lost). One query: the
        twin hands the bits over when it answers."""
        for reply in self.bus.session.get(self.keys.uav(self.uav_id, "handover"), timeout=self.opts.join_timeout_s):
            if reply.ok is None:
                continue
            try:
                h = decode(reply.ok.payload.to_bytes(), QueueHandover)
            except ProtocolError as err:
                self.bus.reject(err.kind, f"handover: {err}")
                continue
            self.queue[0] = h.queue_bits
            return h.slot
        raise ServiceError(f"agent {self.uav_id}: the twin did not answer the queue handover")

    def join_under_way(self, slot: int, step: int) -> None:
        """Start at the handover's `slot` (path step `step` the next to begin): what came before is done."""
        log.warning("agent %d joins its run under way at slot %d with %d bits", self.uav_id, slot, self.queue[0])
        self.mail.done_with(Topic.SQUARE, step - 1)
        self.mail.done_with(Topic.COLLECT, slot - 1)
        self.mail.done_with(Topic.ALLOC, slot - 1)
        if not self.opts.realtime:
            self.mail.done_with(Topic.POLICY, step - 1)
        if self.coverage is not None:
            self.coverage.skip(step)

    def run(self, slot: int = 0) -> None:
        """Fly from `slot` (the handover's) to the run's end."""
        sps = self.scn.fleet.slots_per_step
        step = -(-slot // sps)
        if slot > 0:
            self.join_under_way(slot, step)
        while slot < min(step * sps, self.meta.slots):  # the rest of a step under way: hover
            self.report_pose(slot)
            self.serve_slot(slot)
            slot += 1
        while slot < self.meta.slots:
            if self.vehicle_held():
                return  # like a crashed agent: no token, no telemetry; the twin keeps the queue
            if not self.path_step(step):
                break
            for _ in range(min(sps, self.meta.slots - slot)):
                self.report_pose(slot)
                if self.vehicle_held():
                    return
                self.serve_slot(slot)
                slot += 1
            step += 1
            if step % 20 == 0:
                publish_health(self.bus, self.counters(slot))
        if self.pending is not None:  # the final square closes the last experience
            self.wait_for(lambda: self.pending is None, "the final square", self._timeout())
        counters = self.counters(slot)
        if self.link is not None:
            log.info("agent %d MAVLink: %s", self.uav_id, {name: v for name, v in counters.items() if name != "slot"})
        publish_health(self.bus, counters)


def open_link(uav_id: int, scn: Scenario, mavlink: AgentMavlinkOptions) -> FlightControllerLink:
    """Agent k's link to its flight controller (system id k + 1), flying at the path speed."""
    assert mavlink.fc is not None
    key = pm.load_key(mavlink.key_file) if mavlink.key_file is not None else None
    speed = pm.path_speed_m_s(scn.fleet.step_m, scn.fleet.slots_per_step, scn.slot_s)
    return FlightControllerLink(uav_id + 1, mavlink.fc, key, speed_m_s=speed, setpoint_rate_hz=mavlink.setpoint_rate_hz)


def subscribe_planner_inputs(bus: Bus, uav_id: int, meta: RunMeta) -> None:
    """What the coverage planners read besides the UAV's own square (before the agent's liveliness token:
    the twin publishes nothing before it has every agent's): the coordinated rule every UAV's square, the
    learned planner the twin's PlannerView."""
    if meta.policy == "coordinated":
        for j in range(meta.uavs):
            if j != uav_id:
                bus.subscribe(bus.keys.uav(j, "square"))
    elif meta.policy == "learned":
        bus.subscribe(bus.keys.planner_view)


def serve_agent(uav_id: int, opts: ServiceOptions, bus: Bus, mavlink: AgentMavlinkOptions | None = None) -> None:
    """Join a run as agent k and fly it to its end."""
    keys = bus.keys
    for topic in ("square", "collect"):
        bus.subscribe(keys.uav(uav_id, topic))
    policy = () if opts.realtime else (keys.policy,)  # real time acts on the newest weights, never waits for it
    for key in (keys.alloc, *policy, keys.weights, keys.done):
        bus.subscribe(key)
    bus.watch_liveliness()  # the cloud's token: whether to wait for its answers
    meta = with_local_model(fetch_meta(bus, opts.join_timeout_s), opts)
    scn = scenario_of(meta)
    subscribe_planner_inputs(bus, uav_id, meta)
    link = open_link(uav_id, scn, mavlink) if mavlink is not None and mavlink.fc else None
    autopilot = None
    try:
        if link is not None:
            assert mavlink is not None
            if mavlink.brings_up:
                autopilot = bring_up(uav_id, scn, link, mavlink)
            link.tick()  # the first HEARTBEAT leaves before the liveliness token: the twin knows we fly by MAVLink
            link.start()
            log.info("agent %d: flight controller %s (system %d) from %s%s", uav_id, mavlink.fc,
                     link.sysid, link.local_address, ", signed" if link.mav.signing.sign_outgoing else "")
            if autopilot is not None:
                fly_or_fail(uav_id, autopilot)
        agent = Agent(uav_id, scn, meta, opts, bus, link, autopilot)
        # Before the liveliness token: in a fresh run the twin waits for every token, so this is slot 0.
        start = agent.take_handover()
        bus.announce(agent_service(uav_id))
        if start == 0:  # a fresh run starts with the cloud (the twin waits for it): see its token too
            bus.wait_live(["cloud"], opts.join_timeout_s)
        if agent.follows_weights:
            agent.fetch_weights()
        t0 = time.monotonic()
        agent.run(start)
        log.info("agent %d done in %.1f s", uav_id, time.monotonic() - t0)
        if autopilot is not None and autopilot.flying:
            landed = autopilot.finish()
            log.info("agent %d: vehicle %s", uav_id, "landed and disarmed" if landed else
                     f"not landed: {autopilot.bringup.reason}")
    finally:
        if link is not None:
            link.close()


def bring_up(uav_id: int, scn: Scenario, link: FlightControllerLink, mavlink: AgentMavlinkOptions
             ) -> AutopilotSupervisor:
    """Attach the bring-up of a real autopilot to agent k's link: the EKF origin at the area's
    georeference, takeoff to the optimal altitude of the region under the vehicle."""
    terrain = terrain_of(scn)

    def takeoff_alt() -> float:
        pos = link.position_m
        xy = np.array([[pos[0], pos[1]]]) if pos is not None else np.zeros((1, 2))
        return float(altitude_at(terrain, xy)[0])

    return AutopilotSupervisor(link, pm.GeoOrigin.from_area(scn.area), takeoff_alt, mavlink.bring_up_options,
                               on_line=lambda line: log.warning("agent %d: %s", uav_id, line)).attach()


def fly_or_fail(uav_id: int, autopilot: AutopilotSupervisor) -> None:
    """Wait until the vehicle flies guided. A refusal past the timeouts fails the agent with the autopilot's
    reason; a vehicle held (not ArduPilot or PX4, a link drop, someone else's mode) lets it join and leave."""
    t0 = time.monotonic()
    if autopilot.wait_flying():
        b = autopilot.bringup
        log.info("agent %d: vehicle flying guided %.1f s after its first heartbeat (armed after %.1f s)", uav_id,
                 time.monotonic() - t0, b.warm_up_s() or 0.0)
        return
    b = autopilot.bringup
    if b.phase is Phase.FAILED or not b.done:
        raise ServiceError(f"agent {uav_id}: {b.reason or 'vehicle not flying: ' + b.phase.value}")
