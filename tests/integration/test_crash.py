"""Services killed mid-run (SIGKILL, as a crash) under `uavmec up`, which starts them again.

- An agent: the run goes on, its UAV holds position; it rejoins with the latest weights and its
  queue (the twin hands it back).
- The cloud: the agents fly on their last weights and serve their queues by the safe rule; the
  restarted cloud resumes its learner from the last crash checkpoint (networks, Adam, counters,
  replay memory) and rejoins at the next path step.
No bit is lost: the accounting identity holds over the whole run, the crashed UAV's queue included.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from servicerun import books_imbalance, up_killing

from uavmec.runlog import RunLog

pytestmark = pytest.mark.timeout(300)
ARGS = ["--uavs", "2", "--policy", "dqn", "--checkpoint-every", "4"]
SPS = 5  # slots per path step (MODEL.md default)


def _summary(code: int, err: str, out: Path) -> dict[str, Any]:
    assert code == 0, err[-3000:]
    s: dict[str, Any] = json.loads((out / "summary.json").read_text())
    assert books_imbalance(s) == 0 and s["books_balanced"], books_imbalance(s)
    return s


def _checkpoint_bound(cloud_at: int, killed_at: list[int]) -> tuple[int, int]:
    """The path steps of the kill's trigger and of the last slot heard once it was sent, plus the step the
    twin may have begun unheard: the last checkpoint lies at most 8 steps before the first, after neither."""
    return cloud_at // SPS, killed_at[-1] // SPS + 1


def _check_cloud_resumed(s: dict[str, Any], err: str, out: Path, run_id: str, bound: tuple[int, int]) -> None:
    assert "cloud exited with code -9: restarting it (1)" in err, err[-2000:]
    assert s["service_restarts"]["cloud"] == 1, s
    cloud = (out / "logs" / "cloud.log").read_text()
    found = re.search(rf"resuming run {run_id} from the checkpoint of step (\d+) \((\d+) grad steps, (\d+) samples\)",
                      cloud)
    assert found is not None, cloud[-3000:]
    step, grad, samples = map(int, found.groups())
    # the last checkpoint before the kill (every 4 steps), with the learning done by then: 2 samples a
    # step, less the steps an agent was down and (real time) the step whose learning runs behind
    killed_step, heard_step = bound
    before = cloud[:found.start()]
    written = [int(n) for n in re.findall(r"checkpoint of step (\d+) \(", before)]
    skipped = [int(n) for n in re.findall(r"checkpoint of step (\d+) skipped", before)]
    # at least the newest one the first cloud wrote, and at most two intervals back (a write under way when
    # the kill came, the one before it) plus any it skipped as designed while an earlier write was still busy
    lost = 8 + 4 * sum(n > step for n in skipped)
    assert max(written, default=0) <= step <= heard_step and step % 4 == 0, (step, bound, written[-3:])
    assert killed_step - lost <= step, (step, bound, skipped)
    assert grad > 0 and samples >= 2 * step - 8, (grad, samples)
    assert s["cloud_resumed_grad_steps"] == grad and s["cloud_resumed_at_step"] > killed_step, s
    assert s["train_steps"] > grad, s  # the resumed learner went on learning
    assert s["fallback_slots"] > 0, s  # the agents' safe rule while the cloud was gone
    log = RunLog.load_npz(out / "runlog.npz")
    first = s["cloud_resumed_at_step"] * SPS
    assert (log.share[first:] > 0).any(), "the resumed cloud grants band again"
    assert (log.share[(killed_step + 1) * SPS:first].sum(axis=1) == 0).any(), "no band while it was gone"
    assert np.isfinite(log.urgency).all()


def test_agent_and_cloud_crash_realtime(tmp_path: Path) -> None:
    # A restarted cloud takes 8-20 s to rejoin here (torch imports): 260 slots of runway at speed 4.
    # (At speed 8 a slot is 62 ms, shorter than a gradient step on a loaded machine: the cloud's answers
    # came too late for every slot, and the agents served them all by the safe rule.)
    slots, agent_at, cloud_at = 400, 40, 140
    killed_at: list[int] = []
    code, err, out = up_killing(tmp_path, "crash", [*ARGS, "--slots", str(slots), "--realtime", "--speed", "4"],
                                [(agent_at, "agent", 1), (cloud_at, "cloud", None)], killed_at=killed_at)
    s = _summary(code, err, out)
    # the agent
    assert s["agent_rejoins"] == 1 and s["service_restarts"]["agent-1"] == 1, s
    assert "agent-1 exited with code -9: restarting it (1)" in err, err[-2000:]
    twin = (out / "logs" / "twin.log").read_text()
    assert "agent 1 (re)joins at slot" in twin, twin[-2000:]
    assert s["restored_bits"] > 0, s  # the queue the killed agent held, handed to its successor
    log = RunLog.load_npz(out / "runlog.npz")
    assert log.slots == slots and (log.collected_bits[agent_at + 20:cloud_at, 1] > 0).any()  # it collects again
    # the cloud
    _check_cloud_resumed(s, err, out, "crash", _checkpoint_bound(cloud_at, killed_at))


def test_cloud_crash_lockstep(tmp_path: Path) -> None:
    """Lock-step does not stall on a cloud that is gone: the agents stop waiting for it when its
    liveliness token goes, and wait for it again once its PolicyReady comes back."""
    # Without a cloud the run goes on fast (~170 slots/s): the twin is slowed until the restarted cloud
    # resumes, which took 18 s at load 11 (torch imports), longer than the rest of the run.
    slots, cloud_at = 1400, 125
    killed_at: list[int] = []
    code, err, out = up_killing(tmp_path, "lockcrash", [*ARGS, "--slots", str(slots), "--answer-timeout", "60"],
                                [(cloud_at, "cloud", None)], slow_twin_until="cloud: resuming run lockcrash",
                                killed_at=killed_at)
    s = _summary(code, err, out)
    _check_cloud_resumed(s, err, out, "lockcrash", _checkpoint_bound(cloud_at, killed_at))
    for k in range(2):
        agent = (out / "logs" / f"agent-{k}.log").read_text()
        assert "no cloud: safe allocation" in agent and "the cloud serves again" in agent, agent[-2000:]
    print(f"lock-step cloud crash: resumed at step {s['cloud_resumed_at_step']}, {s['fallback_slots']} fallback "
          f"slots, {s['wall_s']:.1f} s")


def test_agent_crash_lockstep(tmp_path: Path) -> None:
    """Lock-step with an agent killed and restarted: no barrier waits for what the dead agent could not
    send (its last slots' telemetry, its step's experience), so nothing waits out --answer-timeout
    (it stalled every barrier for 20 s and lost the books of 4 slots), and `up` ends with the services."""
    code, err, out = up_killing(tmp_path, "lockagent", [*ARGS, "--uavs", "3", "--slots", "600",
                                                        "--answer-timeout", "60"], [(60, "agent", 1)])
    s = _summary(code, err, out)
    assert s["agent_rejoins"] == 1 and s["service_restarts"]["agent-1"] == 1, s
    assert s["skipped_answers"] == 0 and s["fallback_slots"] == 0, s
    assert s["train_steps"] > 0, s
    logs = {name: (out / "logs" / f"{name}.log").read_text() for name in ("twin", "cloud")}
    assert "(re)joins at slot" in logs["twin"], logs["twin"][-2000:]
    assert "incomplete after" not in logs["cloud"] and "within" not in logs["twin"], logs
    assert "ended without the telemetry" not in err, err[-2000:]


def test_cloud_crash_lockstep_learned(tmp_path: Path) -> None:
    """The learned planner's learner is in the crash checkpoint too (cloud.coverage_ckpt): the restarted
    cloud goes on from the checkpoint's gradient steps and replay, not from the shipped model."""
    # K = 5: n-step 20, then 128 samples after 26 more steps: gradient steps from step 46 (slot 230) on
    slots, cloud_at = 1000, 330
    killed_at: list[int] = []
    code, err, out = up_killing(tmp_path, "lockcov", ["--uavs", "5", "--policy", "learned", "--learn",
                                                      "--checkpoint-every", "4", "--slots", str(slots),
                                                      "--answer-timeout", "60"],
                                [(cloud_at, "cloud", None)], slow_twin_until="cloud: resuming run lockcov",
                                killed_at=killed_at)
    s = _summary(code, err, out)
    assert "cloud exited with code -9: restarting it (1)" in err and s["service_restarts"]["cloud"] == 1, err[-2000:]
    cloud = (out / "logs" / "cloud.log").read_text()
    found = re.search(r"resuming run lockcov from the checkpoint of step (\d+) \((\d+) grad steps, (\d+) samples\)",
                      cloud)
    assert found is not None, cloud[-3000:]
    step, grad, samples = map(int, found.groups())
    killed_step, heard_step = _checkpoint_bound(cloud_at, killed_at)
    assert killed_step - 8 <= step <= heard_step and step % 4 == 0, (step, killed_step, heard_step)
    # samples from step 20 on, 5 a step (the window lags n-step behind); one gradient step a step from 46 on
    assert samples == 5 * (step - 20) and grad == step - 46 + 1, (samples, grad, step)
    assert s["cloud_resumed_grad_steps"] == grad and s["train_steps"] > grad, s
