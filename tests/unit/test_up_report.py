"""What `uavmec up` says: its final line, summary.json as strict JSON, a failed service's own words,
and no restart of a service that fails the same way twice."""

from __future__ import annotations

import collections
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from uavmec import launcher
from uavmec.launcher import Child, ServiceFailed, _mind, final_line, trouble
from uavmec.preflight import check_locator, error_lines
from uavmec.runlog import RunLog, json_text, strict, write_outputs

BASE = {"slots": 100, "uavs": 2, "wall_s": 2.0, "slots_per_s": 50.0, "mean_urgency": 1.5, "mean_queue_bits": 3e6,
        "fallback_slots": 0, "rejected_inputs": {}, "bus_dropped": {"twin": 0, "cloud": 0}}


def _strict_load(text: str) -> Any:
    def refuse(name: str) -> None:
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_summary_json_is_strict(tmp_path: Path) -> None:
    summary = {**BASE, "mean_loss": float("nan"), "slots_per_s": math.inf, "x": [np.float64("nan"), np.int64(3)]}
    write_outputs(tmp_path, RunLog.empty(3, 2), summary, np.zeros((1, 1)), (10.0, 10.0), pictures=False)
    back = _strict_load((tmp_path / "summary.json").read_text())
    assert back["mean_loss"] is None and back["slots_per_s"] is None and back["x"] == [None, 3]
    with pytest.raises(ValueError):
        json.dumps({"a": math.nan}, allow_nan=False)  # the rule json_text keeps: never a bare NaN
    assert json_text({"a": math.nan}) == '{"a": null}' and strict((1.0, math.inf)) == [1.0, None]


def test_only_runlog_writes_summary_json() -> None:
    """summary.json has one writer (runlog.write_outputs, strict JSON); nothing else dumps it."""
    root = Path(__file__).resolve().parents[2]
    writers = []
    for pkg in ("core", "protocol", "runtime", "twin", "agents", "cloud", "uavmec"):
        for py in (root / pkg).rglob("*.py"):
            text = py.read_text()
            if "summary.json" in text and "json.dump" in text and py.name != "runlog.py":
                writers += [f"{py.relative_to(root)}:{i + 1}" for i, line in enumerate(text.splitlines())
                            if "json.dump" in line and "allow_nan=False" not in line and "summary" in line]
    assert not writers, f"summary.json written without runlog.json_text: {writers}"


def test_final_line_says_what_went_wrong(tmp_path: Path) -> None:
    clean = final_line(BASE, tmp_path)
    assert clean == (f"100 slots in 2.0 s (50.0 slots/s) over 4 processes: mean urgency 1.50, mean queue 3e+06 "
                     f"bits -> {tmp_path}")
    bad = {**BASE, "fallback_slots": 120, "deadline_misses": 4, "skipped_answers": 2,
           "rejected_inputs": {"twin": {"stale": 3, "malformed": 1}, "agent-0": {"stale": 2}},
           "bus_dropped": {"twin": 0, "cloud": 5}, "service_restarts": {"cloud": 1}}
    assert trouble(bad) == ["120 fallback slots (no allocation in time: the agents' safe rule)",
                            "4 deadline misses of 200 slot-UAV pairs (2.00 %)", "2 answers the twin went on without",
                            ("rejected inputs: 1 malformed, 5 stale (came after their slot or step was done); "
                             "by service agent-0 2, twin 4"), "bus drops: cloud 5", "restarts: cloud 1"]
    (tmp_path / "cloud.ckpt").write_bytes(b"\0" * 12_345_678)
    line = final_line(bad, tmp_path)
    assert line.endswith(f"; restarts: cloud 1; cloud.ckpt 12.3 MB -> {tmp_path}") and "\n" not in line


def test_error_lines(tmp_path: Path) -> None:
    log = tmp_path / "twin.log"
    log.write_text("2026 twin INFO starting\nuavmec: error: --gcs notaurl: expected HOST:PORT\n")
    assert error_lines(log) == ["uavmec: error: --gcs notaurl: expected HOST:PORT"]
    log.write_text("Traceback (most recent call last):\n  File \"x.py\", line 1\n    boom()\n"
                   "cloud.learner.CheckpointError: learner checkpoint /x does not exist\n")
    assert error_lines(log) == ["cloud.learner.CheckpointError: learner checkpoint /x does not exist"]
    log.write_text("2026 uavmec.agent ERROR lost the link\n2026 uavmec.agent INFO bye\n")
    assert error_lines(log) == ["2026 uavmec.agent ERROR lost the link"]
    assert error_lines(log, since=len("2026 uavmec.agent ERROR lost the link\n")) == []
    log.write_text("all fine\n")
    assert error_lines(log) == [] and error_lines(tmp_path / "none.log") == []


def test_locator_checks() -> None:
    assert check_locator("tcp/127.0.0.1:7447", probe=False) == []
    assert "not a Zenoh locator" in check_locator("127.0.0.1:7447")[0]
    assert "port in 1..65535" in check_locator("tcp/127.0.0.1:99999")[0]


def _failing_child(tmp_path: Path, name: str, said: str, code: int = 2) -> Child:
    (tmp_path / "logs").mkdir(exist_ok=True)
    f = open(tmp_path / "logs" / f"{name}.log", "ab")
    start = f.tell()
    script = f"import sys; print({said!r}, flush=True); sys.exit({code})"
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=f, stderr=subprocess.STDOUT)
    proc.wait()
    return Child(name, ["-c", script], proc, f, start)


def test_a_service_failing_the_same_way_twice_is_not_restarted(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                                                ) -> None:
    said = "uavmec: error: learner checkpoint /m.pt does not exist"
    started: list[str] = []

    def start(name: str, cmd: list[str], argv: list[str], out: Path, env: dict[str, str], *,
              append: bool = False) -> Child:
        started.append(name)
        return _failing_child(tmp_path, name, said)

    monkeypatch.setattr(launcher, "_start", start)
    children = [_failing_child(tmp_path, "cloud", said)]
    restarts: collections.Counter[str] = collections.Counter()
    failures: dict[str, tuple[int, tuple[str, ...]]] = {}
    _mind(children, restarts, [], tmp_path, {}, failures)  # the first failure: started again
    assert started == ["cloud"] and restarts["cloud"] == 1
    with pytest.raises(ServiceFailed, match="failed the same way twice") as err:
        _mind(children, restarts, [], tmp_path, {}, failures)
    assert said in str(err.value) and "exited with code 2" in str(err.value)
    assert started == ["cloud"]
    children[0].log_file.close()


def _file_run(asm: Any, live: list[list[bool]], heard: list[list[bool]]) -> None:
    from protocol.messages import AgentTelemetry, RunDone, WorldSlot

    for t, (lv, hd) in enumerate(zip(live, heard, strict=True)):
        asm.on_world(WorldSlot(slot=t, step=t // 5, sim_time_s=float(t), urgency=1.0, gain=[1e-7] * 2,
                               uav_x_m=[0.0, 1.0], uav_y_m=[0.0, 1.0], generated_bits=0, sensor_buffer_bits=0,
                               live=lv))
        for k in np.flatnonzero(hd):
            asm.on_telemetry(AgentTelemetry(slot=t, uav_id=int(k), queue_bits=0, collected_bits=0, processed_bits=0,
                                            offloaded_bits=0, power_w=1.0, f_hz=1e9, p_w=0.5, share=0.5, action=8,
                                            weights_version=0, alloc_source="cloud", rejected={}))
    asm.on_done(RunDone(slots=len(live), generated_bits=0, sensor_buffer_bits=0, urgency=1.0))


def test_lock_step_does_not_wait_for_the_telemetry_of_an_agent_that_died() -> None:
    """A killed agent's last slots before the twin noticed it gone never bring telemetry: up must not
    wait for them (it waited its 3600 s timeout); a slot whose agent was live and may still answer, it does."""
    from uavmec.monitor import RunAssembler

    T, F = True, False
    live = [[T, T]] * 3 + [[T, F]] * 2 + [[T, T]] * 3
    heard = [[T, T]] * 2 + [[T, F]] * 3 + [[T, T]] * 2 + [[T, F]]  # agent 1 died in slot 2, back in slot 5
    asm = RunAssembler(len(live), 2)
    _file_run(asm, live, heard)
    unheard = asm.unheard()
    assert unheard[:, 0].sum() == 0 and unheard[:, 1].tolist() == [F] * 7 + [T]  # slot 7 may still come
    assert not asm.complete() and asm.complete(every_telemetry=False)
    assert asm.describe_unheard() == "UAV 1: 1 slot(s) in 7..7"
    _file_run(asm, live, [[T, T]] * len(live))
    assert asm.complete()
