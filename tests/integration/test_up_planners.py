"""The coverage planners in the distributed runtime: lock-step `uavmec up` equals `uavmec sim` slot for slot.

- `--policy learned --learn`, learning online: the agents act with the shipped model's numpy copy, send their
  transitions to the cloud (PlannerExperience), which trains the coverage learner (replay, target network)
  and broadcasts versioned weights; the run is long enough for gradient steps (train_steps > 0, equal).
- `--policy learned` (the default: the shipped model, greedily, as `--eval` says too).
- `--policy coordinated`: every agent runs the same sequential conflict resolution over every UAV's square.
- A bad model file stops `up` with one line naming it before any process starts.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from uavmec.launcher import uavmec_command

pytestmark = pytest.mark.timeout(240)


def _args(policy: str, uavs: int, slots: int, *extra: str) -> list[str]:
    return ["--uavs", str(uavs), "--seed", "7", "--policy", policy, "--slots", str(slots), "--no-pictures",
            "--quiet", *extra]


def _sim_and_up(tmp_path: Path, args: list[str], *, save: bool = False) -> tuple[dict[str, object], dict[str, object]]:
    """Both runs (`save`: each saves its model to OUT/m.planner); their timeseries must be equal."""
    from uavmec.cli import main

    def out(d: str) -> list[str]:
        return ["--out", str(tmp_path / d)] + (["--save-model", str(tmp_path / d / "m.planner")] if save else [])

    assert main(["sim", *args, *out("sim")]) == 0
    res = subprocess.run([*uavmec_command(), "up", *args, *out("up"), "--answer-timeout", "60"],
                         capture_output=True, text=True, timeout=200)
    assert res.returncode == 0, res.stderr[-3000:]
    a, b = (tmp_path / "sim" / "timeseries.csv").read_text(), (tmp_path / "up" / "timeseries.csv").read_text()
    if a != b:
        rows = [(i, x, y) for i, (x, y) in enumerate(zip(a.splitlines(), b.splitlines(), strict=False)) if x != y]
        pytest.fail(f"first differing row {rows[0] if rows else 'length'}; {len(rows)} rows differ")
    s, u = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("sim", "up"))
    for key in ("mean_urgency", "mean_queue_bits", "mean_power_w", "generated_bits", "processed_bits",
                "offloaded_bits", "learn"):
        assert s[key] == u[key], key
    assert u["books_balanced"] and u["mode"] == "lockstep" and u["rejected_inputs"] == {}, u
    assert u.get("fallback_slots", 0) == 0, u
    return s, u


def test_learned_learning_online_up_equals_sim(tmp_path: Path) -> None:
    # K = 5: 5 transitions per path step fill the 128-sample warm-up after 20 + 26 steps (230 slots)
    s, u = _sim_and_up(tmp_path, _args("learned", 5, 300, "--learn"), save=True)
    assert s["learn"] is True
    assert u["train_steps"] == s["train_steps"] > 0, (u["train_steps"], s["train_steps"])
    # the cloud trained what the engine trained: the same weights, byte for byte
    sim_model, up_model = ((tmp_path / d / "m.planner").read_bytes() for d in ("sim", "up"))
    assert up_model == sim_model


def test_learned_as_shipped_up_equals_sim(tmp_path: Path) -> None:
    s, u = _sim_and_up(tmp_path, _args("learned", 3, 150), save=True)
    assert s["learn"] is False and u["train_steps"] == 0
    # --save-model without learning writes the shipped model, as sim does
    sim_model, up_model = ((tmp_path / d / "m.planner").read_bytes() for d in ("sim", "up"))
    assert up_model == sim_model


def test_coordinated_up_equals_sim(tmp_path: Path) -> None:
    _sim_and_up(tmp_path, _args("coordinated", 4, 150))


@pytest.mark.parametrize(("content", "said"), [
    (b"not a model", "no UAVMEC-PLANNER header"),
    (None, "truncated"),
])
def test_bad_model_file_is_one_line_before_any_process(tmp_path: Path, content: bytes | None, said: str) -> None:
    from uavmec.planner_model import DEFAULT_MODEL

    bad = tmp_path / "bad.planner"
    bad.write_bytes(content if content is not None else DEFAULT_MODEL.read_bytes()[:-7])
    out = tmp_path / "up"
    res = subprocess.run([*uavmec_command(), "up", *_args("learned", 3, 50, "--load-model", str(bad)), "--out",
                          str(out)], capture_output=True, text=True, timeout=60)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode == 2 and len(lines) == 1, res.stderr
    assert lines[0].startswith("uavmec: error: --load-model: planner model ") and str(bad) in lines[0], lines
    assert said in lines[0], lines
    assert not (out / "logs").exists(), "a process was started"
