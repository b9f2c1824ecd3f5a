"""`uavmec twin`: the world process and slot clock of the distributed runtime.

Each path step: publish every agent its square's sensor data, collect the agents' actions, move the
UAVs; each slot: run the world, publish the clock (gains, urgency, positions) and every UAV's
collected bits, then (lock-step) wait for every live agent's telemetry. At the end: flush pending
arrivals and publish the books (RunDone) and the urgency map.

With MAVLink on (`TwinMavlinkOptions`: `--mavlink`, `--gcs`), the twin also runs one simulated flight
controller per UAV (system id k = i + 1) on UDP. Agents send their path step's waypoint there as
SET_POSITION_TARGET_LOCAL_NED; in lock-step the twin waits for it (after the AgentAction) so that the
controllers fly exactly the actions' waypoints, flies them slot by slot on the simulated clock and
streams their telemetry (to the agents and a ground station) stamped with the simulated time. The
world itself moves by the kinematics waypoints of the actions, as in `uavmec sim`, so MAVLink in
the loop changes no result; disagreements (late or rejected setpoints) are counted in Health.

Following real vehicles instead (`--fleet-from-autopilots`, twin.fleet): the agents fly real autopilots
(ArduPilot SITL or a vehicle) and relay each vehicle's position every slot; the twin places the UAVs
there, not at the kinematic waypoints, and (lock-step) runs a slot once every vehicle has reported it.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from core import __version__
from core.channel import cloud_distance_m
from core.choices import AllocatorName, PolicyName, needs_square
from core.config import Scenario, dumps_toml, scenario_to_dict
from core.kinematics import HOVER, waypoints
from core.planner_file import read_model
from protocol.codec import encode
from protocol.keys import CLOCK, Topic, agent_service
from protocol.messages import (
    AgentTelemetry,
    Collection,
    Message,
    QueueHandover,
    RunDone,
    RunMeta,
    SensorSquare,
    UavPose,
    UrgencyMap,
    WorldSlot,
    pack_array,
)
from runtime.bus import Bus
from runtime.mailbox import Mailbox, Routes
from runtime.service import ServiceError, ServiceOptions, publish_health, serve_meta
from twin import world as w
from twin.fleet import VehicleFleet
from twin.ledger import QueueLedger
from twin.mavlink_bridge import TwinMavlink, TwinMavlinkOptions
from twin.planner_feed import PlannerFeed

log = logging.getLogger("uavmec.twin")
MAP_CELL_M = 10.0


@dataclass(frozen=True)
class RunSpec:
    """What the twin runs: the run-level options every service learns from RunMeta."""

    slots: int
    policy: PolicyName = "dqn"
    alloc: AllocatorName = "lyapunov"
    learn: bool = True
    model: Path | None = None
    """--policy learned: the planner model file the run flies (RunMeta names it for the agents and the cloud)."""


def run_meta(scn: Scenario, spec: RunSpec, opts: ServiceOptions) -> RunMeta:
    """The run's metadata; a learned run's model file is read here, so a bad one stops the twin with one line."""
    model, digest = "", ""
    if spec.policy == "learned":
        if spec.model is None:
            raise ValueError("--policy learned needs the planner model file (RunSpec.model)")
        model, digest = str(spec.model.resolve()), read_model(spec.model)[2]
    return RunMeta(run_id=opts.run_id, uavmec_version=__version__, seed=scn.seed, uavs=scn.fleet.count,
                   slots=spec.slots, policy=spec.policy, alloc=spec.alloc,
                   mode="realtime" if opts.realtime else "lockstep", speed=opts.speed, learn=spec.learn,
                   model=model, model_sha256=digest,
                   scenario_toml=dumps_toml(scenario_to_dict(scn)), started_unix_ns=time.time_ns())


class Twin:
    """The twin service's state and loop (one instance per run)."""

    def __init__(self, scn: Scenario, spec: RunSpec, opts: ServiceOptions, bus: Bus,
                 mavlink: TwinMavlinkOptions | None = None, follow_vehicles: bool = False) -> None:
        self.scn, self.spec, self.opts, self.bus = scn, spec, opts, bus
        self.n_uavs = scn.fleet.count
        self.keys = bus.keys
        # telemetry: queues for the ledger, power and queue for the flight controllers' telemetry
        routes: Routes = {Topic.ACTION: "step", Topic.TELEMETRY: None}
        if follow_vehicles:
            routes[Topic.POSE] = None  # filed by the fleet (twin.fleet), latest per vehicle
        self.mail = Mailbox(bus, routes, self.n_uavs)
        self.mail.on_message = self._on_message
        self.ledger = QueueLedger(self.n_uavs)
        self.restored_bits = 0
        self.rejoins = 0
        self.ledger_lock = threading.Lock()  # the handover queryable answers from a Zenoh thread
        self.static, self.state, self.streams = w.make_world(scn)
        self.live = np.ones(self.n_uavs, dtype=bool)
        self.step_inputs: tuple[int, list[tuple[str, Message]]] = (-1, [])
        """The last path step's squares (and PlannerView) as sent: for an agent that joins during it."""
        self.slot_period_s = scn.slot_s / opts.speed
        self.skipped = 0
        self.timing = {"squares_s": 0.0, "actions_wait_s": 0.0, "slots_s": 0.0}
        self.feed = PlannerFeed() if spec.policy == "learned" else None
        self.t0 = time.monotonic()
        self.mav: TwinMavlink | None = None
        self.fleet = VehicleFleet(self.state.uav_xy) if follow_vehicles else None
        if mavlink is not None and mavlink.enabled:
            if follow_vehicles:
                raise ServiceError("--fleet-from-autopilots follows real autopilots the agents fly: it cannot run "
                                   "the twin's simulated flight controllers too (drop --mavlink and --gcs)")
            xy = self.state.uav_xy
            self.mav = TwinMavlink(scn, mavlink, xy, w.altitudes_m(self.static, xy))
            log.info("MAVLink: vehicles %s on %s%s%s", self.mav.ports, self.mav.endpoint.host,
                     f", ground station {mavlink.gcs}" if mavlink.gcs else "", ", signed" if self.mav.signed else "")

    def _on_message(self, topic: str, msg: object) -> None:
        if topic == Topic.TELEMETRY and isinstance(msg, AgentTelemetry):
            # Latest-only in the mailbox: the ledger tells a repeated, old or not-yet-run slot.
            with self.ledger_lock:
                refused = self.ledger.reported(msg.uav_id, msg.slot, msg.queue_bits)
            if refused is not None:
                self.bus.reject(refused, f"telemetry of uav {msg.uav_id} slot {msg.slot} (twin at slot "
                                         f"{self.state.slot})")
                return
            if self.mav is not None:
                self.mav.on_agent(msg.uav_id, msg.power_w, msg.queue_bits)
        elif topic == Topic.POSE and isinstance(msg, UavPose) and self.fleet is not None:
            stale = self.fleet.take(msg)
            if stale is not None:
                self.bus.reject(stale, f"pose of uav {msg.uav_id} slot {msg.slot}")

    def sim_now_s(self) -> float:
        """Real time: simulated seconds since the run began."""
        return (time.monotonic() - self.t0) * self.opts.speed

    def sleep_until(self, deadline: float) -> None:
        """Real time: take messages (and fly the flight controllers) until the monotonic `deadline`."""
        if self.mav is None:
            self.mail.wait(lambda: False, max(0.0, deadline - time.monotonic()))
            return
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            self.mail.pump(min(left, 0.02))
            self.mav.tick(self.sim_now_s())

    def _poll_mavlink(self) -> None:
        if self.mav is not None:
            self.mav.poll()

    def counters(self) -> dict[str, int]:
        """Health counters; refused MAVLink input also goes into the bus's rejected counts (Health.rejected)."""
        c = {"slot": int(self.state.slot), "skipped_answers": self.skipped, "restored_bits": self.restored_bits,
             "agent_rejoins": self.rejoins}
        if self.fleet is not None:
            c["vehicles_held"] = self.fleet.held
        if self.mav is not None:
            c.update(self.mav.counters())
            for kind, n in self.mav.refused().items():
                if n > self.bus.rejected[kind]:
                    if not self.bus.rejected[kind]:
                        log.warning("MAVLink input refused (%s); counted in Health", kind)
                    self.bus.rejected[kind] = n
        return c

    def handover(self, k: int) -> QueueHandover:
        """For agent k starting (again): the bits it holds and the first slot it serves. The twin
        hands over the queue its crashed predecessor held, so no bit is lost."""
        with self.ledger_lock:
            bits = self.ledger.restore(k)
            slot = int(self.state.slot)
        self.restored_bits += bits
        if slot > 0:
            self.rejoins += 1
            log.warning("agent %d (re)joins at slot %d: %d bits of its queue handed over", k, slot, bits)
        return QueueHandover(uav_id=k, slot=slot, queue_bits=bits)

    def serve_handover(self) -> object:
        def on_query(query: zenoh.Query) -> None:
            k = self.keys.uav_of(str(query.key_expr))
            if k is None or k >= self.n_uavs:
                self.bus.reject("unknown_uav", f"handover query {query.key_expr}")
                return
            handover = self.handover(k)
            query.reply(self.keys.uav(k, "handover"), encode(handover))
            self.resend_step_inputs(k, handover.slot)

        return self.bus.session.declare_queryable(self.keys.uav("*", "handover"), on_query)

    def agents(self) -> list[str]:
        return [agent_service(i) for i in range(self.n_uavs)]

    def refresh_live(self) -> None:
        alive = self.bus.live()
        live = np.array([agent_service(i) in alive for i in range(self.n_uavs)])
        for i in np.flatnonzero(self.live & ~live):
            log.warning("agent %d is gone: its UAV holds position and collects nothing until it is back", i)
        for i in np.flatnonzero(live & ~self.live):
            log.warning("agent %d is back", i)
        self.live = live

    def live_ids(self) -> list[int]:
        return [int(i) for i in np.flatnonzero(self.live)]

    # -- one path step ---------------------------------------------------------------------------
    def publish_squares(self, step: int) -> None:
        """Every agent its square of path step `step` (and, --policy learned, the PlannerView first)."""
        sent: list[tuple[str, Message]] = []
        if self.feed is not None:
            sent.append((self.keys.planner_view, self.feed.view(self.static, self.state, step)))
        xy = self.state.uav_xy
        learn = self.scn.learning
        if needs_square(self.spec.policy):
            sums = w.square_sums(self.static, self.state, xy)
        else:
            sums = np.zeros((self.n_uavs, learn.grid, learn.grid))
        xs, ys = [float(v) for v in xy[:, 0]], [float(v) for v in xy[:, 1]]
        for i in range(self.n_uavs):
            sent.append((self.keys.uav(i, "square"), SensorSquare(
                step=step, uav_id=i, centre_x_m=xs[i], centre_y_m=ys[i], sight_m=float(learn.sight_m),
                grid=learn.grid, phi_sum=pack_array(sums[i], "<f8"), uav_x_m=xs, uav_y_m=ys)))
        for key, msg in sent:
            self.bus.publish(key, msg)
        self.step_inputs = (step, sent)

    def resend_step_inputs(self, k: int, slot: int) -> None:
        """Agent k (re)joined at `slot`: if that step's squares already went out, send agent k what it
        plans from again (its square; the PlannerView and, coordinated, every square), since they may
        have left before its subscriptions reached us; it would otherwise hover the step and every lock-step
        barrier would wait --answer-timeout for it. Others may hear a duplicate (and count it)."""
        step, sent = self.step_inputs
        if slot <= 0 or step != slot // self.scn.fleet.slots_per_step:
            return
        own = self.keys.uav(k, "square")
        for key, msg in sent:
            if key == own or not isinstance(msg, SensorSquare) or self.spec.policy == "coordinated":
                self.bus.publish(key, msg)

    def gather_actions(self, step: int, first_slot_deadline: float) -> np.ndarray:
        """Every agent's action for the step; an agent that does not answer hovers (keeps its setpoint)."""
        if self.opts.realtime:
            self.sleep_until(first_slot_deadline)
        else:
            self._wait_answers(Topic.ACTION, step)
        actions = np.full(self.n_uavs, HOVER, dtype=np.int64)
        for i in range(self.n_uavs):
            msg = self.mail.get(Topic.ACTION, step, i)
            if msg is not None:
                actions[i] = msg.action
        self.mail.done_with(Topic.ACTION, step)
        return actions

    def _wait_answers(self, topic: str, index: int) -> None:
        """Lock-step barrier: until every live agent answered (agents that vanish stop counting)."""
        def ready() -> bool:
            self.refresh_live()
            return self.mail.have(topic, index, self.live_ids())

        if not self.mail.wait(ready, self.opts.answer_timeout_s, idle=self._poll_mavlink):
            late = [i for i in self.live_ids() if self.mail.get(topic, index, i) is None]
            self.skipped += len(late)
            log.warning("no %s %d from agents %s within %.0f s: going on without them", topic, index, late,
                        self.opts.answer_timeout_s)

    # -- one slot --------------------------------------------------------------------------------
    def run_slot(self, step: int) -> float:
        out = w.run_slot(self.static, self.state, self.streams)
        self.state = out.state
        t = out.state.slot - 1
        xy = self.state.uav_xy
        self.bus.publish(self.keys.world_slot, WorldSlot(
            slot=t, step=step, sim_time_s=(t + 1) * self.scn.slot_s, urgency=out.urgency,
            gain=[float(g) for g in out.gain], uav_x_m=[float(v) for v in xy[:, 0]],
            uav_y_m=[float(v) for v in xy[:, 1]], generated_bits=self.state.generated_bits,
            sensor_buffer_bits=w.sensor_buffer_bits(self.state), live=[bool(v) for v in self.live]))
        dist = cloud_distance_m(xy, self.scn.radio)
        with self.ledger_lock:  # a handover sits before or after this slot's deliveries, never between
            self.ledger.delivered(t, out.collected_bits)
            for i in range(self.n_uavs):
                self.bus.publish(self.keys.uav(i, "collect"), Collection(
                    slot=t, uav_id=i, collected_bits=int(out.collected_bits[i]), gain=float(out.gain[i]),
                    cloud_distance_m=float(dist[i])))
        return out.urgency

    def publish_map(self, slot: int) -> None:
        """The urgency map after `slot` slots (periodically for viewers, and the final one)."""
        grid = w.urgency_grid(self.static, self.state, MAP_CELL_M)
        self.bus.publish(self.keys.urgency_map, UrgencyMap(slot=slot, cell_m=MAP_CELL_M, nx=grid.shape[0],
                                                           ny=grid.shape[1], phi=pack_array(grid, "<f4")))

    def run(self, progress: bool = False) -> RunDone:
        sps = self.scn.fleet.slots_per_step
        self.t0 = t0 = time.monotonic()
        slot = step = 0
        if self.mav is not None:  # the agents' heartbeats are in (they fly by MAVLink); first telemetry out
            self.mav.tick(0.0)
        while slot < self.spec.slots:
            if self.opts.map_every and step % self.opts.map_every == 0:
                self.publish_map(slot)
            self.refresh_live()
            ta = time.monotonic()
            self.publish_squares(step)
            tb = time.monotonic()
            actions = self.gather_actions(step, t0 + (slot + 1) * self.slot_period_s)
            self.timing["squares_s"] += tb - ta
            self.timing["actions_wait_s"] += time.monotonic() - tb
            self.move(waypoints(self.state.uav_xy, actions, self.scn.fleet.step_m, self.scn.area))
            # The world does not depend on the queues, so in lock-step the twin runs the whole step and
            # the agents and cloud follow slot by slot; the only feedback, the actions, is awaited above.
            for _ in range(min(sps, self.spec.slots - slot)):
                if self.opts.realtime:
                    self.sleep_until(t0 + (slot + 1) * self.slot_period_s)
                self.follow_vehicles(slot)
                tc = time.monotonic()
                urgency = self.run_slot(step)
                if self.mav is not None:
                    if self.opts.realtime:
                        self.mav.bank.set_urgency(urgency)
                        self.mav.tick(self.sim_now_s())
                    else:
                        self.mav.slot_done((slot + 1) * self.scn.slot_s, urgency)
                self.timing["slots_s"] += time.monotonic() - tc
                slot += 1
            step += 1
            if step % 20 == 0:
                publish_health(self.bus, self.counters())
        # The agents' last observation (their final experience for the learner), then the books.
        self.publish_squares(step)
        self.state = w.flush(self.static, self.state, self.streams)
        self.publish_map(slot)
        done = RunDone(slots=slot, generated_bits=self.state.generated_bits,
                       sensor_buffer_bits=w.sensor_buffer_bits(self.state), urgency=float(
                           self.state.sensors.staleness.mean()))
        self.bus.publish(self.keys.done, done)
        log.info("twin timing over %d slots: %s", slot, {k: round(v, 2) for k, v in self.timing.items()})
        counters = self.counters()
        if self.mav is not None:
            log.info("MAVLink: %s", {k: v for k, v in counters.items() if k.startswith("mavlink_")})
            rejected = self.mav.rejected()
            if rejected:
                log.warning("MAVLink: rejected setpoints/packets by reason: %s", rejected)
        publish_health(self.bus, counters)
        return done

    def move(self, targets: np.ndarray) -> None:
        """The path step's waypoints (K, 2): the flight controllers fly them (MAVLink on) and the UAVs jump (or
        glide) there, except where the twin follows real vehicles (each slot places them: `follow_vehicles`)."""
        if self.mav is not None:
            self.fly_by_mavlink(targets)
        if self.fleet is None:
            self.state = w.move_uavs(self.static, self.state, targets, self.streams, active=self.live)

    def follow_vehicles(self, slot: int) -> None:
        """--fleet-from-autopilots: the UAVs where their vehicles reported being at the end of `slot` (lock-step:
        once every live vehicle reported it; real time: the latest reports, a vehicle a path step behind holds)."""
        fleet = self.fleet
        if fleet is None:
            return
        tw = time.monotonic()
        if self.opts.realtime:
            fleet.hold_late(slot - self.scn.fleet.slots_per_step, self.live_ids(), "a path step behind")
        else:
            def reported() -> bool:
                self.refresh_live()
                return not fleet.waiting_for(slot, self.live_ids())

            if not self.mail.wait(reported, self.opts.answer_timeout_s):
                self.skipped += len(fleet.hold_late(slot, self.live_ids(),
                                                    f"none within {self.opts.answer_timeout_s:.0f} s"))
        self.timing["vehicles_wait_s"] = self.timing.get("vehicles_wait_s", 0.0) + time.monotonic() - tw
        if slot == 0:
            log.info("first slot: %d of %d vehicles reported where they are", int(fleet.active(self.live).sum()),
                     self.n_uavs)
        self.state = w.place_uavs(self.static, self.state, fleet.xy.copy(), self.streams, fleet.active(self.live))

    def fly_by_mavlink(self, targets: np.ndarray) -> None:
        """The path step's waypoints (K, 2) are what the flight controllers must fly: hold the UAVs whose
        agent is gone, fly those whose agent has no MAVLink link; lock-step: wait for the others' setpoints."""
        assert self.mav is not None
        late = self.mav.fly_step(self.live_ids(), targets, w.altitudes_m(self.static, targets),
                                 wait=not self.opts.realtime)
        if late:
            log.warning("MAVLink: UAVs %s not flying their action's waypoint within %.1f s", late,
                        self.mav.opts.setpoint_wait_s)


def serve_twin(scn: Scenario, spec: RunSpec, opts: ServiceOptions, bus: Bus,
               mavlink: TwinMavlinkOptions | None = None, follow_vehicles: bool = False) -> RunDone:
    """Run the twin on an open bus: wait for the run's services, then the whole run (`follow_vehicles`: the
    UAVs where their autopilots report them, twin.fleet)."""
    twin = Twin(scn, spec, opts, bus, mavlink, follow_vehicles)
    try:
        return _serve(twin, scn, spec, opts, bus)
    finally:
        if twin.mav is not None:
            twin.mav.close()


def _serve(twin: Twin, scn: Scenario, spec: RunSpec, opts: ServiceOptions, bus: Bus) -> RunDone:
    keys = bus.keys
    bus.subscribe(keys.uav("*", "action"))
    bus.subscribe(keys.uav("*", "telemetry"))
    if twin.fleet is not None:
        bus.subscribe(keys.uav("*", "pose"))
    # The twin holds the world (sensor buffers, positions, random streams) and is not checkpointed:
    # one that restarts cannot resume its run, so it refuses to join one already under way.
    joined = sorted(n for n in bus.present() if n in ("twin", "cloud") or n.startswith("agent-"))
    if joined:
        raise ServiceError(f"run {opts.run_id!r} is already under way ({', '.join(joined)} joined it): a twin "
                           "cannot resume a run; start a new one with another --run-id")
    bus.watch_liveliness()
    meta = run_meta(scn, spec, opts)
    agents = twin.agents()
    strays: set[str] = set()  # agents outside 0..K-1 that asked for the run: the run is misconfigured
    queryable = serve_meta(bus, meta, lambda who: _note_stray(who, agents, strays))
    handover = twin.serve_handover()
    bus.announce()
    need = ["cloud", *agents, *opts.wait_for]
    fleet = (f"--uavs {len(agents)}: agents 0..{len(agents) - 1}; with compose, UAVMEC_UAVS must equal the "
             "number of agent services")

    def no_strays(_: object = None) -> None:
        if strays:
            raise ServiceError(f"run {opts.run_id!r} cannot start: {', '.join(sorted(strays))} asked to join a "
                               f"run of {fleet}")

    missing = bus.wait_live(need, opts.join_timeout_s, no_strays)
    no_strays()
    if missing and not opts.realtime:
        raise ServiceError(_cannot_start(opts, missing, fleet))
    bus.publish(keys.meta, meta)
    bus.announce(CLOCK)  # the run is under way: a cloud that (re)starts now joins it mid-run
    try:
        return twin.run()
    finally:
        del queryable, handover


def _note_stray(who: str, agents: list[str], strays: set[str]) -> None:
    if who.startswith("agent-") and who not in agents:
        strays.add(who)


def _cannot_start(opts: ServiceOptions, missing: set[str], fleet: str) -> str:
    """Why a lock-step run cannot start: the services that never appeared (agents: K may be wrong)."""
    why = f" (the run has {fleet})" if any(m.startswith("agent-") for m in missing) else ""
    return (f"lock-step run {opts.run_id!r} cannot start: {sorted(missing)} never appeared within "
            f"{opts.join_timeout_s:.0f} s{why}")
