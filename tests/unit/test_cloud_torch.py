"""A cloud that learns nothing never imports torch (about 2 CPU-s on the first slot's path); one that learns
sets torch up as its process shell asks (`CloudOptions.torch_threads`). Each case runs in a fresh interpreter:
this test process has torch loaded already."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

SCRIPT = """
import json, sys
from cloud.service import Cloud, CloudOptions
from core.config import Scenario
from protocol.keys import Keys
from runtime.bus import Bus, Endpoints
from runtime.service import ServiceOptions
from twin.service import RunSpec, run_meta
from uavmec.planner_model import DEFAULT_MODEL

policy, learn = sys.argv[1], sys.argv[2] == "learn"
scn = Scenario().with_(fleet={"count": 2})
opts = ServiceOptions(run_id="torch-test")
spec = RunSpec(slots=10, policy=policy, learn=learn, model=DEFAULT_MODEL if policy == "learned" else None)
with Bus(Keys("torch-test"), Endpoints(), "cloud") as bus:
    cloud = Cloud(scn, run_meta(scn, spec, opts), opts, bus, CloudOptions(torch_threads=1))
    torch = sys.modules.get("torch")
    print(json.dumps({"torch": torch is not None, "threads": torch.get_num_threads() if torch else None,
                      "learning": cloud.learning}))
"""


def cloud_built(policy: str, learn: bool) -> dict[str, object]:
    out = subprocess.run([sys.executable, "-c", SCRIPT, policy, "learn" if learn else "eval"],
                         capture_output=True, text=True, timeout=120, check=True)
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


@pytest.mark.parametrize(("policy", "learn"), [("learned", False), ("greedy", True), ("coordinated", False)])
def test_a_cloud_that_learns_nothing_never_imports_torch(policy: str, learn: bool) -> None:
    assert cloud_built(policy, learn) == {"torch": False, "threads": None, "learning": False}


@pytest.mark.parametrize(("policy", "learn"), [("learned", True), ("dqn", True), ("dqn", False)])
def test_a_cloud_with_a_learner_sets_torch_up(policy: str, learn: bool) -> None:
    # the DQN's cloud holds its network even under --eval: it serves the weights the agents act on
    assert cloud_built(policy, learn) == {"torch": True, "threads": 1, "learning": learn}
