"""Rebuilding a run's log from its messages (live, for `uavmec up`, or from an MCAP recording)."""

from __future__ import annotations

import time
from typing import Any, NamedTuple

import numpy as np

from core.books import Books
from protocol.keys import Topic
from protocol.messages import BUS_DROPPED, AgentTelemetry, Health, RunDone, UrgencyMap, WorldSlot
from uavmec.runlog import RunLog


class _Alloc(NamedTuple):
    f_hz: np.ndarray
    p_w: np.ndarray
    share: np.ndarray


class RunAssembler:
    """Files WorldSlot, AgentTelemetry, UrgencyMap and RunDone into a RunLog of `slots` x `uavs`."""

    def __init__(self, slots: int, uavs: int, slot_period_s: float | None = None) -> None:
        """slot_period_s: real time, live (the launcher): a UAV's telemetry of slot t heard more than a
        slot period after the twin's clock of slot t, or never, is a deadline miss."""
        self.log = RunLog.empty(slots, uavs)
        self.slot_period_s = slot_period_s
        self.world_at = np.full(slots, np.nan)
        self.late = 0
        self.uavs = uavs
        self.seen_world = np.zeros(slots, dtype=bool)
        self.seen_tel = np.zeros((slots, uavs), dtype=bool)
        self.gone = np.zeros((slots, uavs), dtype=bool)
        """agents the twin did not count as live in a slot (WorldSlot.live): none of their telemetry comes."""
        self.processed = np.zeros(uavs, dtype=np.int64)
        self.offloaded = np.zeros(uavs, dtype=np.int64)
        self.fallbacks = 0
        self.done: RunDone | None = None
        self.urgency_map: UrgencyMap | None = None
        self.health: dict[str, Health] = {}
        self.last_slot = -1

    def on_message(self, topic: str, m: Any) -> None:
        """File one message by its topic (others are ignored)."""
        if topic == Topic.WORLD_SLOT:
            self.on_world(m)
        elif topic == Topic.TELEMETRY:
            self.on_telemetry(m)
        elif topic == Topic.DONE:
            self.on_done(m)
        elif topic == Topic.URGENCY_MAP:
            self.on_map(m)
        elif isinstance(m, Health):
            self.health[m.service] = m

    def service_figures(self) -> dict[str, Any]:
        """summary.json figures from the services' last Health reports: inputs refused, agents that
        rejoined a run under way and the queue bits handed back to them, the learner's steps."""
        out: dict[str, Any] = {"rejected_inputs": self.rejected_inputs()}
        twin, cloud = self.health.get("twin"), self.health.get("cloud")
        if twin is not None:
            out["agent_rejoins"] = twin.counters.get("agent_rejoins", 0)
            out["restored_bits"] = twin.counters.get("restored_bits", 0)
        if cloud is not None and "grad_steps" in cloud.counters:  # as `uavmec sim` reports it
            out["train_steps"] = cloud.counters["grad_steps"]
        if cloud is not None and cloud.counters.get("resumed_at_step"):  # a restarted cloud's last run
            out["cloud_resumed_at_step"] = cloud.counters["resumed_at_step"]
            out["cloud_resumed_grad_steps"] = cloud.counters.get("resumed_grad_steps", 0)
        out["fallback_slots"] = self.fallbacks  # served by the agents' safe rule: no allocation in time
        if twin is not None:
            out["skipped_answers"] = twin.counters.get("skipped_answers", 0)  # the twin went on without them
        if self.slot_period_s is not None:
            out["deadline_misses"] = self.deadline_misses()
        out["bus_dropped"] = {name: h.counters.get(BUS_DROPPED, 0) for name, h in sorted(self.health.items())}
        return out

    def deadline_misses(self) -> int:
        """Real time: slot-UAV pairs whose telemetry came a slot period late, or never (slots the twin ran)."""
        slots = self.done.slots if self.done is not None else self.last_slot + 1
        return self.late + int((~self.seen_tel[:slots]).sum())

    def rejected_inputs(self) -> dict[str, dict[str, int]]:
        """What each service refused (malformed, out of range, spoofed...), from its last Health report."""
        return {name: dict(h.rejected) for name, h in sorted(self.health.items()) if h.rejected}

    def on_world(self, m: WorldSlot) -> None:
        t = m.slot
        if t >= self.log.slots or len(m.gain) != self.uavs:
            return
        self.log.urgency[t] = m.urgency
        self.log.uav_x_m[t] = m.uav_x_m
        self.log.uav_y_m[t] = m.uav_y_m
        self.log.gain[t] = m.gain
        self.gone[t] = np.logical_not(m.live)
        self.seen_world[t] = True
        self.world_at[t] = time.monotonic()
        self.last_slot = max(self.last_slot, t)

    def on_telemetry(self, m: AgentTelemetry) -> None:
        t, k = m.slot, m.uav_id
        if t >= self.log.slots or k >= self.uavs or self.seen_tel[t, k]:
            return
        lg = self.log
        lg.queue_bits[t, k] = m.queue_bits
        lg.power_w[t, k] = m.power_w
        lg.collected_bits[t, k] = m.collected_bits
        lg.action[t, k] = m.action
        lg.f_hz[t, k], lg.p_w[t, k], lg.share[t, k] = m.f_hz, m.p_w, m.share
        self.processed[k] += m.processed_bits
        self.offloaded[k] += m.offloaded_bits
        self.fallbacks += m.alloc_source == "fallback"
        if self.slot_period_s is not None and not self.seen_tel[t, k]:
            # (the clock of slot t not heard yet: NaN, on time)
            self.late += bool(time.monotonic() - self.world_at[t] > self.slot_period_s)
        self.seen_tel[t, k] = True

    def on_done(self, m: RunDone) -> None:
        self.done = m

    def on_map(self, m: UrgencyMap) -> None:
        self.urgency_map = m

    def complete(self, every_telemetry: bool = True) -> bool:
        """Every slot's clock (and, lock-step, the telemetry that can still come: `unheard`) arrived, and
        the twin's books."""
        return self.done is not None and bool(self.seen_world.all()) and (not every_telemetry
                                                                          or not self.unheard().any())

    def unheard(self) -> np.ndarray:
        """(slot, UAV) pairs whose telemetry has not come and still may: not those of an agent the twin
        counted gone, nor those of an agent that died before sending them (the UAV's next slot with
        any news counts it gone: a killed agent's last slots before the twin noticed)."""
        state = np.where(self.seen_tel, 1, np.where(self.gone, 2, 0))
        out = state == 0
        for k in np.flatnonzero(out.any(axis=0)):
            news = np.flatnonzero(state[:, k])  # slots with telemetry or gone
            nxt = np.searchsorted(news, np.flatnonzero(out[:, k]), side="right")
            died = np.zeros(nxt.shape, dtype=bool)
            died[nxt < len(news)] = state[news[nxt[nxt < len(news)]], k] == 2
            out[np.flatnonzero(out[:, k])[died], k] = False
        return out

    def describe_unheard(self) -> str:
        """The unheard pairs by UAV, as slot ranges (for a line on the console)."""
        parts, unheard = [], self.unheard()
        for k in np.flatnonzero(unheard.any(axis=0)):
            t = np.flatnonzero(unheard[:, k])
            parts.append(f"UAV {k}: {len(t)} slot(s) in {t[0]}..{t[-1]}")
        return "; ".join(parts)

    def result(self) -> tuple[RunLog, Books]:
        """The log (cut at the last slot the twin ran) and the books."""
        slots = self.done.slots if self.done is not None else self.last_slot + 1
        lg = self.log.truncated(slots)
        # Real time: a slot whose telemetry never came (a late or crashed agent) keeps the UAV's last
        # queue; it processed, offloaded and drew nothing that the books do not already have.
        for t, k in zip(*np.nonzero(~self.seen_tel[:slots]), strict=True):
            if t > 0:
                lg.queue_bits[t, k] = lg.queue_bits[t - 1, k]
        w = np.full(self.uavs, 1.0 / self.uavs)  # w_k = 1/K, summed as the engine does (np.dot per slot)
        lg.weighted_power_w[:] = [float(np.dot(w, row)) for row in lg.power_w]
        queue_end = int(lg.queue_bits[-1].sum()) if slots else 0
        gen = self.done.generated_bits if self.done is not None else 0
        buf = self.done.sensor_buffer_bits if self.done is not None else 0
        return lg, Books(gen, buf, queue_end, int(self.processed.sum()), int(self.offloaded.sum()))
