"""`uavmec agent --id k`: one UAV's companion computer in the distributed runtime.

Holds the UAV's edge queue and its random streams. Each path step: its square's sensor data ->
observation -> (its previous experience to the cloud) -> action with the shared network (lock-step:
the weights PolicyReady names) -> AgentAction. Each slot: the bits it collected and the cloud's
allocation -> serve the queue -> AgentTelemetry. Without an allocation in time (the cloud is gone)
it applies the safe rule: edge processing at the closed-form f* of its own queue, no offloading.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from agents.edge import serve
from agents.pilot import Choice, PolicyName, agent_streams, decide, observation_of
from agents.policy import RAW_FORMAT, Policy, load_weights_payload
from cloud.lyapunov import optimal_frequency
from protocol.codec import ProtocolError, decode_weights
from protocol.keys import agent_service
from protocol.messages import (
    AgentAction,
    AgentTelemetry,
    Allocation,
    Collection,
    Experience,
    PolicyReady,
    RunDone,
    RunMeta,
    SensorSquare,
    pack_array,
)
from twin.kinematics import waypoints
from uavmec.bus import Bus
from uavmec.config import Scenario
from uavmec.mailbox import Mailbox, Route
from uavmec.service import ServiceOptions, fetch_meta, publish_health, scenario_of

log = logging.getLogger("uavmec.agent")


class Agent:
    """Agent k's state and loop."""

    def __init__(self, k: int, scn: Scenario, meta: RunMeta, opts: ServiceOptions, bus: Bus) -> None:
        if not 0 <= k < scn.fleet.count:
            raise ValueError(f"agent id {k} is outside this run's UAVs 0..{scn.fleet.count - 1}")
        self.k, self.scn, self.meta, self.opts, self.bus = k, scn, meta, opts, bus
        self.keys = bus.keys
        self.mail = Mailbox(bus, {"uav/*/square": Route(SensorSquare, "step"),
                                  "uav/*/collect": Route(Collection, "slot"),
                                  "cloud/alloc": Route(Allocation, "slot"),
                                  "cloud/policy": Route(PolicyReady, "step"),
                                  "twin/done": Route(RunDone, None)}, scn.fleet.count)
        self.streams = [agent_streams(scn.seed, k)]
        self.policy: PolicyName = meta.policy
        self.net = Policy(scn.learning, scn.fleet.slots_per_step) if meta.policy == "dqn" else None
        self.weights_version = -1
        self.queue = np.zeros(1, dtype=np.int64)
        self.last_alloc: Allocation | None = None
        self.fallbacks = 0
        self.pending: tuple[np.ndarray, int, float] | None = None
        self.action = 8
        self.collected_step = 0

    # -- weights ---------------------------------------------------------------------------------
    def adopt_weights(self) -> None:
        w = self.mail.weights
        if self.net is None or w is None or w.header.version <= self.weights_version:
            return
        if w.header.format != RAW_FORMAT:
            self.bus.reject("schema", f"weights format {w.header.format!r}")
            return
        try:
            load_weights_payload(self.net.net, w.payload)
        except ValueError as err:
            self.bus.reject("range", f"weights: {err}")
            return
        self.weights_version = w.header.version
        self.net.version = w.header.version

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
                from uavmec.mailbox import Weights

                self.mail.weights = Weights(header, payload)
        self.adopt_weights()

    # -- one path step ---------------------------------------------------------------------------
    def wait_for(self, ready: Any, what: str, timeout_s: float) -> bool:
        ok: bool = self.mail.wait(ready, timeout_s)
        if not ok:
            log.warning("agent %d: no %s within %.1f s", self.k, what, timeout_s)
        return ok

    def path_step(self, step: int) -> bool:
        """Observe, report the previous experience, decide and announce; False if the run ended."""
        if not self.wait_for(lambda: self.mail.get("uav/*/square", step, self.k) is not None
                             or "twin/done" in self.mail.latest, f"square of step {step}", self._timeout()):
            return True
        sq: SensorSquare | None = self.mail.take("uav/*/square", step, self.k)
        if sq is None:
            return False
        uav_xy = np.column_stack([sq.uav_x_m, sq.uav_y_m])
        ids = np.array([self.k])
        square = sq.phi()[None]
        obs = observation_of(square, uav_xy, ids, self.scn) if self.policy == "dqn" else None
        if self.pending is not None and obs is not None:
            o, a, r = self.pending
            self.bus.publish(self.keys.uav(self.k, "experience"), Experience(
                step=step - 1, uav_id=self.k, action=a, reward=r, grid=self.scn.learning.grid,
                obs=pack_array(o, "<f4"), next_obs=pack_array(obs[0], "<f4")))
            self.pending = None
        if step * self.scn.fleet.slots_per_step >= self.meta.slots:
            return False  # the final square only closes the last experience
        if self.net is not None:
            if not self.opts.realtime:
                self.wait_for(lambda: self.mail.get("cloud/policy", step) is not None, f"policy of step {step}",
                              self._timeout())
                ready = self.mail.get("cloud/policy", step)
                if ready is not None:
                    self.wait_for(lambda: self.mail.weights is not None
                                  and self.mail.weights.header.version >= ready.weights_version,
                                  f"weights v{ready.weights_version}", self._timeout())
            self.adopt_weights()
        choice: Choice = decide(self.policy, step, square, obs, uav_xy, ids, self.scn, self.streams, self.net,
                                explore_on=self.meta.learn)
        self.action = int(choice.actions[0])
        target = waypoints(uav_xy[ids], choice.actions, self.scn.fleet.step_m, self.scn.area)[0]
        self.bus.publish(self.keys.uav(self.k, "action"), AgentAction(
            step=step, uav_id=self.k, action=self.action, target_x_m=float(target[0]), target_y_m=float(target[1]),
            epsilon=choice.epsilon, weights_version=max(self.weights_version, 0)))
        if choice.observation is not None and self.meta.learn:
            self.pending = (choice.observation[0], self.action, 0.0)
        self.mail.done_with("uav/*/square", step)
        self.mail.done_with("cloud/policy", step)
        return True

    # -- one slot --------------------------------------------------------------------------------
    def serve_slot(self, slot: int) -> None:
        if not self.wait_for(lambda: self.mail.get("uav/*/collect", slot, self.k) is not None,
                             f"collection of slot {slot}", self._timeout()):
            return
        col: Collection = self.mail.take("uav/*/collect", slot, self.k)
        budget = self._timeout() if not self.opts.realtime else 0.8 * self.scn.slot_s / self.opts.speed
        self.mail.wait(lambda: self.mail.get("cloud/alloc", slot) is not None, budget)
        alloc: Allocation | None = self.mail.get("cloud/alloc", slot)
        scn = self.scn
        if alloc is not None:
            self.last_alloc = alloc
            f, p, a, source = alloc.f_hz[self.k], alloc.p_w[self.k], alloc.share[self.k], "cloud"
        else:  # the safe rule: process on board at f*(Q), offload nothing (no band was granted)
            self.fallbacks += 1
            k = scn.fleet.count
            f = float(optimal_frequency(self.queue.astype(float), scn.lyapunov.V, weights=np.array([1.0 / k]),
                                        compute=scn.compute, slot_s=scn.slot_s)[0])
            p, a, source = 0.0, 0.0, "fallback"
        step = serve(self.queue, np.array([col.collected_bits]), np.array([f]), np.array([p]), np.array([a]),
                     np.array([col.gain]), scn.compute, scn.radio, scn.slot_s)
        self.queue = step.queue_bits
        self.collected_step += col.collected_bits
        self.bus.publish(self.keys.uav(self.k, "telemetry"), AgentTelemetry(
            slot=slot, uav_id=self.k, queue_bits=int(self.queue[0]), collected_bits=col.collected_bits,
            processed_bits=int(step.processed_bits[0]), offloaded_bits=int(step.offloaded_bits[0]),
            power_w=float(step.power_w[0]), f_hz=f, p_w=p, share=a, action=self.action,
            weights_version=max(self.weights_version, 0), alloc_source=source,  # type: ignore[arg-type]
            rejected=dict(self.bus.rejected)))
        self.mail.done_with("uav/*/collect", slot)
        self.mail.done_with("cloud/alloc", slot)

    def _timeout(self) -> float:
        return self.opts.answer_timeout_s if not self.opts.realtime else 5.0 * self.scn.slot_s / self.opts.speed + 1.0

    def run(self) -> None:
        sps = self.scn.fleet.slots_per_step
        slot = step = 0
        while slot < self.meta.slots and "twin/done" not in self.mail.latest:
            if not self.path_step(step):
                break
            for _ in range(min(sps, self.meta.slots - slot)):
                self.serve_slot(slot)
                slot += 1
            if self.pending is not None:
                o, a, _ = self.pending
                self.pending = (o, a, self.collected_step / self.scn.learning.reward_scale_bits)
            self.collected_step = 0
            step += 1
            if step % 20 == 0:
                publish_health(self.bus, {"slot": slot, "fallbacks": self.fallbacks})
        if self.pending is not None:
            self.path_step(step)  # the final square closes the last experience
        publish_health(self.bus, {"slot": slot, "fallbacks": self.fallbacks})


def serve_agent(k: int, opts: ServiceOptions, bus: Bus) -> None:
    """Join a run as agent k and fly it to its end."""
    keys = bus.keys
    for topic in ("square", "collect"):
        bus.subscribe(keys.uav(k, topic))
    for key in (keys.alloc, keys.policy, keys.weights, keys.done):
        bus.subscribe(key)
    meta = fetch_meta(bus, opts.join_timeout_s)
    agent = Agent(k, scenario_of(meta), meta, opts, bus)
    bus.announce(agent_service(k))
    if agent.net is not None:
        agent.fetch_weights()
    t0 = time.monotonic()
    agent.run()
    log.info("agent %d done in %.1f s", k, time.monotonic() - t0)
