"""`uavmec cloud`: the per-slot allocator and the central learner of the distributed runtime.

Inputs are taken in a fixed order, never arrival order: slot by slot, UAV by UAV. Each slot: the
twin's gains and every live agent's queue after the previous slot -> (f, p, a) for all UAVs. Each
path step (DQN): every live agent's experience of the previous step, pushed in UAV order, one
gradient step, the new weights, and PolicyReady (which weights act at this step).

Crash and restart (`--checkpoint FILE`): every `--checkpoint-every` path steps the learner's whole
state (networks, Adam, counters, sampling rng, the replay memory) goes to FILE, an append-only log
(cloud.ckpt_log) written by a background thread: each checkpoint appends only the replay frames
stored since the previous one and a small state record, so the slot loop waits only for copies of
the networks, Adam and the sample ring (~32 MB at R = 84: tens of ms), never for the whole replay (the
learned planner's much smaller learner goes to FILE whole, cloud.coverage_ckpt). A
cloud that starts while the twin's clock already runs (its `clock` token is there) joins the run at
the next path step, resuming from FILE if it holds this run's learner (else learning starts over).
The experiences of the steps since that checkpoint are lost; nothing else is. Meanwhile the agents
fly on their last weights and serve their queues by the safe rule (agents.service). Weights are
versioned by the path step at which they were published, so the versions a resumed cloud publishes
are newer than any the agents hold.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import zenoh

from core.allocate import allocate_live, allocator_for
from core.config import Scenario
from core.coverage import MODEL_FORMAT
from core.planner_file import read_run_model, write_model
from core.qnet import RAW_FORMAT
from protocol.codec import encode_weights
from protocol.keys import CLOCK, Topic, agent_service
from protocol.messages import Allocation, Experience, PlannerExperience, PolicyReady, RunMeta
from runtime.bus import Bus
from runtime.mailbox import Mailbox
from runtime.service import ServiceError, ServiceOptions, fetch_meta, publish_health, scenario_of, with_local_model

# The learners' modules import torch (about 2 s of CPU, on the first slot's path), so they are imported where a
# learner is built: a cloud that learns nothing (the rule policies, the learned planner as shipped) never loads it.
if TYPE_CHECKING:
    from cloud.ckpt_log import CheckpointLog
    from cloud.coverage_learner import CoverageLearner
    from cloud.learner import Learner
    from cloud.learning import FrameChain

log = logging.getLogger("uavmec.cloud")


@dataclass(frozen=True)
class CloudOptions:
    """The cloud's own options (CLI `uavmec cloud`)."""

    load_model: Path | None = None
    """a DQN checkpoint to start a fresh run from."""
    save_model: Path | None = None
    """where to write the DQN checkpoint at the end."""
    checkpoint: Path | None = None
    """the crash checkpoint: written every `checkpoint_every` path steps, resumed from on a restart."""
    checkpoint_every: int = 50
    """path steps between crash checkpoints."""
    weights_every: int = 1
    """path steps between weight broadcasts (1: the agents act on the newest weights, as `uavmec sim`;
    more: the actors lag the learner by up to that many steps, for less traffic: a K=32 real-time run
    sends a 6.7 MB blob to every agent at each broadcast)."""
    torch_threads: int | None = None
    """the process's torch threads, set when a learner is built (the `uavmec cloud` shell: 1; None: leave
    torch as it is, as an in-process caller wants)."""


class Cloud:
    """The cloud service's state and loop."""

    def __init__(self, scn: Scenario, meta: RunMeta, opts: ServiceOptions, bus: Bus,
                 cloud_opts: CloudOptions | None = None) -> None:
        self.scn, self.meta, self.opts, self.bus = scn, meta, opts, bus
        self.copts = cloud_opts = cloud_opts or CloudOptions()
        if min(cloud_opts.checkpoint_every, cloud_opts.weights_every) < 1:
            raise ValueError(f"checkpoint_every and weights_every must be >= 1: {cloud_opts}")
        self.n_uavs = scn.fleet.count
        self.keys = bus.keys
        self.dqn = meta.policy == "dqn"
        # the learned planner (learning on): its own learner and experience topic, weights a step late
        self.coverage: CoverageLearner | None = None
        self.model_meta: dict[str, object] = {}
        self.coverage_ids: list[int] = []
        """the UAVs whose experiences the learned planner's n-step window holds."""
        learns_coverage = meta.policy == "learned" and meta.learn
        if (self.dqn or learns_coverage) and cloud_opts.torch_threads is not None:
            from cloud.network import configure_torch

            configure_torch(cloud_opts.torch_threads)
        if learns_coverage:
            from cloud.learning import make_coverage_learner

            net, self.model_meta = read_run_model(meta.model, meta.model_sha256)
            self.coverage = make_coverage_learner(scn, net)
        self.experience_topic = Topic.PLANNER_EXPERIENCE if self.coverage is not None else Topic.EXPERIENCE
        self.mail = Mailbox(bus, {Topic.WORLD_SLOT: "slot", Topic.DONE: None,
                                  Topic.TELEMETRY: "slot",
                                  self.experience_topic: "step"}, self.n_uavs)
        self.alloc = allocator_for(scn, meta.alloc)
        self.learning = (self.dqn or self.coverage is not None) and meta.learn
        self.learner: Learner | None = None
        self.frames: FrameChain | None = None
        if self.dqn:
            from cloud.learning import FrameChain, make_learner

            self.learner, self.frames = make_learner(scn, cloud_opts.load_model), FrameChain()
        self.queue = np.zeros(self.n_uavs)
        self.published_version = -1
        self.published_grad_steps = -1
        self.weights_blob = b""
        self.losses: list[float] = []
        self.trainer: threading.Thread | None = None
        self.writer: threading.Thread | None = None
        self.next_learn_step = 1
        self.live_in_slot: dict[int, np.ndarray] = {}
        """WorldSlot.live of the recent slots: whose telemetry and experience a barrier can expect."""
        self.counters = {"resumed_at_step": 0, "resumed_grad_steps": 0, "checkpoints": 0,
                         "checkpoint_bytes": 0, "checkpoint_stall_us_max": 0}
        self.ckpt_log: CheckpointLog | None = None
        if cloud_opts.checkpoint is not None and self.dqn:
            from cloud.ckpt_log import CheckpointLog

            self.ckpt_log = CheckpointLog(cloud_opts.checkpoint)
        """the DQN's append-only checkpoint log (the learned planner's checkpoint is one file: cloud.coverage_ckpt)."""
        self.mail.on_message = self._on_message
        self.timing = {"experience_wait_s": 0.0, "train_s": 0.0, "weights_s": 0.0, "alloc_wait_s": 0.0,
                       "alloc_s": 0.0}

    def _on_message(self, topic: str, msg: object) -> None:
        if topic == self.experience_topic:
            self.start_training()

    def live_ids(self, slot: int | None = None) -> list[int]:
        """Agents alive now (their liveliness token) and, given `slot`, counted live by the twin in that
        slot: an agent restarted since was not there to send that slot's telemetry or that step's
        experience, and waiting for it would stall the run by --answer-timeout at every barrier."""
        alive = self.bus.live()
        then = self.live_in_slot.get(slot) if slot is not None else None
        return [i for i in range(self.n_uavs) if agent_service(i) in alive and (then is None or then[i])]

    def _barrier(self, topic: str, index: int) -> list[int]:
        """Lock-step: wait for every live agent's entry; real time: take what is there now."""
        if self.opts.realtime:
            self.mail.drain()
        else:
            ok = self.mail.wait(lambda: self.mail.have(topic, index, self.live_ids(index)),
                                self.opts.answer_timeout_s)
            if not ok:
                log.warning("cloud: %s %d incomplete after %.0f s", topic, index, self.opts.answer_timeout_s)
        return [i for i in range(self.n_uavs) if self.mail.get(topic, index, i) is not None]

    # -- learning --------------------------------------------------------------------------------
    def publish_weights(self, step: int) -> None:
        """The online weights, if a gradient step changed them since they were last published (or
        this cloud has published none yet) and it is a broadcast step, versioned by the path step."""
        learner = self.learner or self.coverage
        if learner is None:
            return
        due = step % self.copts.weights_every == 0 and learner.grad_steps != self.published_grad_steps
        if due or self.published_version < 0:
            if self.coverage is not None:
                self.weights_blob = encode_weights(step, self.coverage.scoring_net().to_bytes(), MODEL_FORMAT)
            else:
                from cloud.network import weights_payload

                assert self.learner is not None
                self.weights_blob = encode_weights(step, weights_payload(self.learner.online), RAW_FORMAT)
            self.bus.publish_bytes(self.keys.weights, self.weights_blob)
            self.published_version, self.published_grad_steps = step, learner.grad_steps

    def _train(self, msgs: list[Experience], step: int) -> None:
        """Push the experiences of step `step - 1` (UAV order) and take one gradient step (MODEL.md §1.9 6-8)."""
        ta = time.monotonic()
        if self.coverage is not None:
            self._train_coverage(msgs)  # type: ignore[arg-type]
            self.timing["train_s"] += time.monotonic() - ta
            return
        from cloud.learning import Transition

        assert self.learner is not None and self.frames is not None
        pairs = [m.arrays() for m in msgs]
        obs = np.stack([p[0] for p in pairs])
        nxt = np.stack([p[1] for p in pairs])
        actions = np.array([m.action for m in msgs], dtype=np.int64)
        tr = Transition(obs, None, actions, np.array([m.reward for m in msgs]))
        loss = self.frames.learn(self.learner, tr, nxt, step)
        if loss is not None:
            self.losses.append(loss)
        self.timing["train_s"] += time.monotonic() - ta

    def _train_coverage(self, msgs: list[PlannerExperience]) -> None:
        """The learned planner's step as the engine takes it: the K transitions, then one gradient step.

        Its n-step returns follow each UAV over consecutive steps: when the UAVs that answered change (an
        agent gone or back), the unfinished window is dropped, as between two episodes."""
        assert self.coverage is not None
        ids = [m.uav_id for m in msgs]
        if ids != self.coverage_ids:
            self.coverage.end_episode()
            self.coverage_ids = ids
        pairs = [m.arrays() for m in msgs]
        self.coverage.observe(np.stack([p[0] for p in pairs]), np.array([m.action for m in msgs], dtype=np.int64),
                              np.array([m.reward for m in msgs], dtype=np.float64), np.stack([p[1] for p in pairs]))
        loss = self.coverage.train_step()
        if loss is not None:
            self.losses.append(loss)

    def start_training(self, *, partial: bool = False) -> bool:
        """Begin the next gradient step in the background once its experiences are complete
        (`partial`: with whichever live agents answered); True if a step is under way.

        The agents send the experience of step s - 1 as soon as they have o(s), while the slots of
        step s - 1 are still being served, so training overlaps those slots. The result does not
        depend on timing: the batch is pushed in UAV order and only this thread touches the learner.
        """
        if self.trainer is not None:
            return True
        if not self.learning:
            return False
        step = self.next_learn_step
        topic = self.experience_topic
        live = self.live_ids((step - 1) * self.scn.fleet.slots_per_step)  # live when it acted in step - 1
        if partial:
            live = [i for i in live if self.mail.get(topic, step - 1, i) is not None]
        if not live or not self.mail.have(topic, step - 1, live):
            return False
        msgs = [self.mail.get(topic, step - 1, i) for i in live]
        self.mail.done_with(topic, step - 1)
        self.trainer = threading.Thread(target=self._train, args=(msgs, step), name=f"train-{step}", daemon=True)
        self.trainer.start()
        return True

    def learn(self, step: int) -> None:
        """Make sure the gradient step for `step` (on the experiences of step - 1) has been taken.

        Lock-step waits for every live agent's experience. Real time is called a path step late
        (`run`) and takes what is there: the experiences of step - 1 came during step `step`, and
        their gradient step ran in the background then, started by the message hook.
        The wait files messages, whose hook may itself start the step: hence the predicate.
        """
        assert step == self.next_learn_step, (step, self.next_learn_step)
        ta = time.monotonic()
        topic = self.experience_topic
        if self.opts.realtime:
            self.mail.drain()
        elif not self.mail.wait(self.start_training, self.opts.answer_timeout_s):
            log.warning("cloud: %s %d incomplete after %.0f s", topic, step - 1, self.opts.answer_timeout_s)
        if not self.start_training(partial=True):  # nobody answered in time: no gradient step
            self.mail.done_with(topic, step - 1)
        if self.trainer is not None:
            self.trainer.join()
            self.trainer = None
        self.timing["experience_wait_s"] += time.monotonic() - ta
        self.next_learn_step = step + 1

    def policy_ready(self, step: int) -> None:
        ta = time.monotonic()
        self.publish_weights(step)
        self.timing["weights_s"] += time.monotonic() - ta
        self.bus.publish(self.keys.policy, PolicyReady(
            step=step, weights_version=max(self.published_version, 0), grad_steps=self.grad_steps(),
            loss=self.losses[-1] if self.losses else None,
            replay_samples=len(self.learner.memory) if self.learner is not None else
            self.coverage.size if self.coverage is not None else 0,
            epsilon=self.coverage.cfg.eps_end if self.coverage is not None else None))

    def grad_steps(self) -> int:
        learner = self.learner or self.coverage
        return learner.grad_steps if learner is not None else 0

    # -- allocation ------------------------------------------------------------------------------
    def allocate(self, slot: int) -> None:
        ta = time.monotonic()
        budget = self.opts.answer_timeout_s if not self.opts.realtime else 10 * self.scn.slot_s / self.opts.speed
        self.mail.wait(lambda: self.mail.get(Topic.WORLD_SLOT, slot) is not None, budget)
        world = self.mail.get(Topic.WORLD_SLOT, slot)
        if world is None:
            log.warning("cloud: no clock for slot %d", slot)
            return
        if slot > 0:
            for i in self._barrier(Topic.TELEMETRY, slot - 1):
                self.queue[i] = self.mail.get(Topic.TELEMETRY, slot - 1, i).queue_bits
            self.mail.done_with(Topic.TELEMETRY, slot - 1)
        live = np.array(world.live, dtype=bool)
        self.live_in_slot[slot] = live
        self.live_in_slot.pop(slot - 4 * self.scn.fleet.slots_per_step, None)  # the barriers look a step back
        tb = time.monotonic()
        self.timing["alloc_wait_s"] += tb - ta
        # Only UAVs whose agent is up share the band: a crashed agent's UAV gets none of it.
        a = allocate_live(self.alloc, self.queue.copy(), np.array(world.gain), live)
        self.bus.publish(self.keys.alloc, Allocation(
            slot=slot, scheme=self.meta.alloc, f_hz=[float(v) for v in a.f_hz],
            p_w=[float(v) for v in a.p_w], share=[float(v) for v in a.share],
            live=[bool(v) for v in live], objective=float(a.objective)))
        self.mail.done_with(Topic.WORLD_SLOT, slot)
        self.timing["alloc_s"] += time.monotonic() - tb

    # -- crash checkpoints ------------------------------------------------------------------------
    def checkpoint(self, step: int) -> None:
        """Every `checkpoint_every` path steps (after the step's gradient step: the learner is idle):
        snapshot the learner and write it from a background thread (the run does not wait for the disk)."""
        path = self.copts.checkpoint
        if path is None or (self.learner or self.coverage) is None or not self.learning \
                or step % self.copts.checkpoint_every:
            return
        if self.writer is not None and self.writer.is_alive():
            log.warning("cloud: checkpoint of step %d skipped, the previous one is still being written", step)
            return
        from cloud import coverage_ckpt
        from cloud.ckpt_log import LogError

        extra = {"run_id": self.meta.run_id, "step": step, "losses": len(self.losses)}
        t0 = time.perf_counter()  # what the slot loop waits for: copies of the small state only
        save: Callable[[], tuple[int, int]]
        if self.coverage is not None:
            state = coverage_ckpt.snapshot(self.coverage, extra)
            samples = state["size"]

            def save() -> tuple[int, int]:
                size = coverage_ckpt.write(state, path)
                return size, size
        else:
            assert self.learner is not None and self.ckpt_log is not None
            state = self.learner.snapshot(include_replay=True, extra=extra, frames=False)
            ckpt, snap = self.ckpt_log, self.ckpt_log.snapshot(state, self.learner.memory)
            samples = state["replay_size"]

            def save() -> tuple[int, int]:
                return ckpt.write(snap), ckpt.end
        stall_us = round((time.perf_counter() - t0) * 1e6)
        self.counters["checkpoint_stall_us_max"] = max(self.counters["checkpoint_stall_us_max"], stall_us)

        def write() -> None:
            t = time.monotonic()
            try:
                added, total = save()
            except (OSError, LogError) as err:
                log.error("cloud: checkpoint %s not written: %s", path, err)
                return
            self.counters["checkpoints"] += 1
            self.counters["checkpoint_bytes"] = total
            log.info("cloud: checkpoint of step %d (%d grad steps, %d samples) in %.2f s: %.1f MB appended, "
                     "%s %.1f MB; the slot loop waited %.1f ms", step, state["grad_steps"], samples,
                     time.monotonic() - t, added / 1e6, path.name, total / 1e6, stall_us / 1e3)

        self.writer = threading.Thread(target=write, name=f"checkpoint-{step}", daemon=True)
        self.writer.start()

    def restore(self) -> None:
        """Restore the learner from this run's checkpoint, if there is one (before the cloud announces
        itself: agents that see it wait for its answers)."""
        path = self.copts.checkpoint
        if not self.learning or (self.learner or self.coverage) is None:
            return
        if path is None or not path.exists():
            log.warning("cloud: joining run %s under way without a checkpoint: learning starts over",
                        self.meta.run_id)
            return
        from cloud import coverage_ckpt
        from cloud.learner import CheckpointError

        try:
            if self.coverage is not None:
                extra = coverage_ckpt.restore(self.coverage, path)
                samples = self.coverage.size
            else:
                assert self.learner is not None and self.ckpt_log is not None
                extra = self.learner.load_log(self.ckpt_log)
                samples = len(self.learner.memory)
        except (CheckpointError, coverage_ckpt.CoverageCheckpointError) as err:
            raise ServiceError(f"cannot resume: {err}") from err
        if extra.get("run_id") != self.meta.run_id:
            raise ServiceError(f"checkpoint {path} belongs to run {extra.get('run_id')!r}, not "
                               f"{self.meta.run_id!r}: remove it or give another --checkpoint")
        self.counters["resumed_grad_steps"] = self.grad_steps()
        log.warning("cloud: resuming run %s from the checkpoint of step %s (%d grad steps, %d samples)",
                    self.meta.run_id, extra.get("step"), self.grad_steps(), samples)

    def rejoin(self) -> int:
        """Join the run under way: wait for the twin's clock; returns the path step to start at (the
        next one: the agents serve the step under way by the safe rule)."""
        sps = self.scn.fleet.slots_per_step
        if not self.mail.wait(lambda: bool(self.mail.box[Topic.WORLD_SLOT]) or Topic.DONE in self.mail.latest,
                              self.opts.join_timeout_s):
            raise ServiceError(f"run {self.meta.run_id!r}: its clock runs but no slot came within "
                               f"{self.opts.join_timeout_s:.0f} s")
        # everything heard so far: the newest slot is the one under way (those heard while this cloud was
        # still building its learner, torch's imports, are past, and answering them would come too late)
        self.mail.drain()
        if Topic.DONE in self.mail.latest:
            log.warning("cloud: run %s ended before this cloud could rejoin it", self.meta.run_id)
            self.next_learn_step = -(-self.meta.slots // sps) + 1  # nothing left to learn
            return self.next_learn_step
        step = max(s for s, _ in self.mail.box[Topic.WORLD_SLOT]) // sps + 1
        self.mail.done_with(Topic.WORLD_SLOT, step * sps - 1)
        self.mail.done_with(Topic.TELEMETRY, step * sps - 2)
        self.mail.done_with(self.experience_topic, step - 2)
        self.next_learn_step = step
        self.counters["resumed_at_step"] = step
        log.warning("cloud: rejoins run %s at path step %d (slot %d), %.1f s after opening its session",
                    self.meta.run_id, step, step * sps, self.bus.uptime_s())
        return step

    def health(self, slot: int) -> None:
        publish_health(self.bus, {"slot": slot, "grad_steps": self.grad_steps(), **self.counters})

    def run(self, first_step: int = 0) -> None:
        """Allocate every slot from `first_step`'s first to the run's end; learn and publish the policy
        at every path step."""
        sps = self.scn.fleet.slots_per_step
        # Real time never holds the slot clock for learning: the gradient step on the experiences of
        # step s - 1 runs in the background during step s and its weights act from step s + 1. The learned
        # planner learns so in lock-step too, as the engine does (it acts, then learns from the previous step).
        lag = 1 if self.opts.realtime or self.coverage is not None else 0
        for slot in range(first_step * sps, self.meta.slots):
            if slot % sps == 0:
                step = slot // sps
                if self.learning and step - lag >= max(1, self.next_learn_step):
                    self.learn(step - lag)
                self.policy_ready(step)
                self.checkpoint(step)
            self.allocate(slot)
            if slot % 100 == 0:
                self.health(slot)
        if self.learning:  # up to the last step's transition, as the engine does (learned: its last but one)
            last = -(-self.meta.slots // sps) + (0 if self.coverage is not None else 1)
            for step in range(max(1, self.next_learn_step), last):
                self.learn(step)
        if self.copts.save_model is not None and self.learner is not None:
            self.learner.save(self.copts.save_model)
        if self.copts.save_model is not None and self.coverage is not None:
            write_model(self.coverage.scoring_net(), self.copts.save_model,
                        {**self.model_meta, "online_steps": self.coverage.grad_steps})  # as `uavmec sim` saves it
        elif self.copts.save_model is not None and self.meta.policy == "learned":  # --eval: the shipped model
            net, model_meta = read_run_model(self.meta.model, self.meta.model_sha256)
            write_model(net, self.copts.save_model, {**model_meta, "online_steps": 0})
        if self.writer is not None:
            self.writer.join()
        self.health(self.meta.slots)
        log.info("cloud timing: %s", {k: round(v, 2) for k, v in self.timing.items()})


def serve_cloud(opts: ServiceOptions, bus: Bus, cloud_opts: CloudOptions | None = None) -> None:
    """Join a run (its meta from the twin), then allocate and learn until its last slot. A run whose
    clock already runs is joined at its next path step (a restart: `Cloud.resume`)."""
    keys = bus.keys
    for key in (keys.world_slot, keys.done, keys.uav("*", "telemetry"), keys.uav("*", "experience"),
                keys.uav("*", Topic.PLANNER_EXPERIENCE)):
        bus.subscribe(key)
    bus.watch_liveliness()
    meta = with_local_model(fetch_meta(bus, opts.join_timeout_s), opts)
    cloud = Cloud(scenario_of(meta), meta, opts, bus, cloud_opts)
    under_way = CLOCK in bus.present()

    def on_weights_query(query: zenoh.Query) -> None:
        if cloud.weights_blob:
            query.reply(keys.weights, cloud.weights_blob)

    queryable = bus.session.declare_queryable(keys.weights, on_weights_query)
    if under_way:
        cloud.restore()
    bus.announce("cloud")
    if under_way:
        first_step = cloud.rejoin()
    else:  # lock-step: every agent must see the first weights, so wait until they are all up
        bus.wait_live([agent_service(i) for i in range(cloud.n_uavs)], opts.join_timeout_s)
        first_step = 0
    t0 = time.monotonic()
    cloud.run(first_step)
    log.info("cloud done in %.1f s", time.monotonic() - t0)
    del queryable
