"""Realistic instances of every protocol message, for the contract tests and for anyone else's tests.

Values are what a paper-sized run sends (K = 9 UAVs, an 84 x 84 observation grid, a 2 km x 2 km area,
bits, watts, hertz, metres), so that a schema or a range that is too tight for real traffic fails here.
Every factory takes keyword overrides: `collection(uav_id=3)`. `FACTORIES[cls]()` builds one of any type;
`as_json(msg)` is its decoded JSON object, the starting point for tests that mutate payloads.

Importable from tests under tests/protocol as `factories` (pytest puts this folder on sys.path).
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.codec import encode
from protocol.messages import (
    JSON_MESSAGES,
    AgentAction,
    AgentTelemetry,
    Allocation,
    Collection,
    Experience,
    Health,
    Message,
    PlannerExperience,
    PlannerView,
    PolicyReady,
    QueueHandover,
    RunDone,
    RunMeta,
    SensorSquare,
    UavPose,
    UrgencyMap,
    WeightsHeader,
    WorldSlot,
    pack_array,
)

K = 9
"""UAVs in the paper's default scenario."""
GRID = 84
"""Side of the observation square fed to the Mnih CNN."""
AREA_M = 2000.0
SEED = 20240607


def rng(seed: int = SEED) -> np.random.Generator:
    return np.random.default_rng(seed)


def uav_positions(k: int = K, seed: int = SEED) -> tuple[list[float], list[float]]:
    """Ground positions (m) of k UAVs spread over the area."""
    xy = rng(seed).uniform(0.0, AREA_M, size=(2, k))
    return [float(v) for v in xy[0]], [float(v) for v in xy[1]]


def phi_grid(grid: int = GRID, seed: int = SEED) -> NDArray[np.float64]:
    """A (grid, grid) float64 map of Phi sums: mostly empty cells, a few busy ones (Alg. 3 input)."""
    r = rng(seed)
    phi = r.exponential(3.5, size=(grid, grid))
    phi[r.random((grid, grid)) < 0.6] = 0.0
    return phi


def obs_grid(grid: int = GRID, seed: int = SEED) -> NDArray[np.float32]:
    """A (grid, grid) float32 network input in [0, 1] with the UAV marks of Alg. 3."""
    o = rng(seed).random((grid, grid), dtype=np.float32)
    o[grid // 2, grid // 2] = 1.0
    return o


# ---------------------------------------------------------------------------------------------


def run_meta(**kw: Any) -> RunMeta:
    fields: dict[str, Any] = dict(
        run_id="paper-fig5_seed7", uavmec_version="0.1.0", seed=7, uavs=K, slots=2000, policy="dqn",
        alloc="lyapunov", mode="lockstep", speed=1.0, learn=True,
        scenario_toml='[world]\nsensors = 20000\narea_m = 2000.0\n\n[uavs]\ncount = 9\nalt_m = 100.0\n'
                      '\n[slot]\ntau_s = 1.0\n\n[learning]\nbatch = 32\ngamma = 0.99\n',
        started_unix_ns=1_765_612_800_123_456_789)
    return RunMeta(**{**fields, **kw})


def world_slot(**kw: Any) -> WorldSlot:
    gains = rng().uniform(2e-8, 8e-7, size=K)
    xs, ys = uav_positions()
    live = [True] * K
    live[4] = False
    fields: dict[str, Any] = dict(
        slot=1234, step=123, sim_time_s=1235.0, urgency=17.25, gain=[float(g) for g in gains], uav_x_m=xs,
        uav_y_m=ys, generated_bits=3_200_000, sensor_buffer_bits=612_000_000, live=live)
    return WorldSlot(**{**fields, **kw})


def run_done(**kw: Any) -> RunDone:
    fields: dict[str, Any] = dict(slots=2000, generated_bits=6_400_000_000, sensor_buffer_bits=598_000_000,
                                  urgency=16.875)
    return RunDone(**{**fields, **kw})


def collection(**kw: Any) -> Collection:
    fields: dict[str, Any] = dict(slot=1234, uav_id=2, collected_bits=2_457_600, gain=3.1e-7,
                                  cloud_distance_m=1412.5)
    return Collection(**{**fields, **kw})


def sensor_square(**kw: Any) -> SensorSquare:
    xs, ys = uav_positions()
    grid = int(kw.get("grid", GRID))
    fields: dict[str, Any] = dict(
        step=123, uav_id=3, centre_x_m=xs[3], centre_y_m=ys[3], sight_m=250.0, grid=grid,
        phi_sum=pack_array(phi_grid(grid), "<f8"), uav_x_m=xs, uav_y_m=ys)
    return SensorSquare(**{**fields, **kw})


def queue_handover(**kw: Any) -> QueueHandover:
    return QueueHandover(**{**dict(uav_id=3, slot=1235, queue_bits=412_345), **kw})


def uav_pose(**kw: Any) -> UavPose:
    fields: dict[str, Any] = dict(slot=1234, uav_id=5, x_m=812.4, y_m=1530.75, alt_m=100.0, target_x_m=862.4,
                                  target_y_m=1580.75, lat_deg=47.397742, lon_deg=8.545594, rejected_setpoints=0)
    return UavPose(**{**fields, **kw})


def urgency_map(**kw: Any) -> UrgencyMap:
    nx, ny = int(kw.get("nx", 40)), int(kw.get("ny", 40))
    phi = rng().gamma(2.0, 8.0, size=(nx, ny)).astype(np.float32)
    fields: dict[str, Any] = dict(slot=1234, cell_m=AREA_M / nx, nx=nx, ny=ny, phi=pack_array(phi, "<f4"))
    return UrgencyMap(**{**fields, **kw})


def agent_action(**kw: Any) -> AgentAction:
    fields: dict[str, Any] = dict(step=123, uav_id=6, action=7, target_x_m=912.4, target_y_m=1480.75,
                                  epsilon=0.137, weights_version=4096)
    return AgentAction(**{**fields, **kw})


def agent_telemetry(**kw: Any) -> AgentTelemetry:
    fields: dict[str, Any] = dict(
        slot=1234, uav_id=6, queue_bits=48_500_000, collected_bits=2_457_600, processed_bits=1_200_000,
        offloaded_bits=2_100_000, power_w=2.35, f_hz=1.2e9, p_w=0.8, share=0.111, action=7, weights_version=4096,
        alloc_source="cloud", rejected={"schema": 1, "non_finite": 0})
    return AgentTelemetry(**{**fields, **kw})


def experience(**kw: Any) -> Experience:
    grid = int(kw.get("grid", GRID))
    fields: dict[str, Any] = dict(
        step=123, uav_id=1, action=4, reward=0.734, grid=grid,
        obs=pack_array(obs_grid(grid, SEED), "<f4"), next_obs=pack_array(obs_grid(grid, SEED + 1), "<f4"))
    return Experience(**{**fields, **kw})


def planner_view(**kw: Any) -> PlannerView:
    nx, ny = int(kw.get("nx", 30)), int(kw.get("ny", 20))
    phi = rng().gamma(2.0, 8.0, size=(nx, ny))
    xs, ys = uav_positions()
    fields: dict[str, Any] = dict(step=123, cell_m=20.0, nx=nx, ny=ny, phi=pack_array(phi, "<f8"), prev_x_m=xs,
                                  prev_y_m=ys, reward=[float(v) for v in rng().exponential(40.0, size=K)])
    return PlannerView(**{**fields, **kw})


def planner_experience(**kw: Any) -> PlannerExperience:
    n = int(kw.get("n_features", 9))
    f = rng().random((2, 9, n), dtype=np.float32)
    fields: dict[str, Any] = dict(step=123, uav_id=1, action=4, reward=37.5, n_features=n,
                                  features=pack_array(f[0], "<f4"), next_features=pack_array(f[1], "<f4"))
    return PlannerExperience(**{**fields, **kw})


def allocation(**kw: Any) -> Allocation:
    live = [True] * K
    live[4] = False
    share = [0.0 if not alive else 1.0 / (K - 1) for alive in live]
    fields: dict[str, Any] = dict(
        slot=1234, scheme="lyapunov", f_hz=[float(f) for f in np.linspace(0.8e9, 1.6e9, K)],
        p_w=[float(p) for p in np.linspace(0.2, 1.0, K)], share=share, live=live, objective=-3.81e7)
    return Allocation(**{**fields, **kw})


def policy_ready(**kw: Any) -> PolicyReady:
    fields: dict[str, Any] = dict(step=124, weights_version=4096, grad_steps=4096, loss=0.0183,
                                  replay_samples=110_000)
    return PolicyReady(**{**fields, **kw})


def weights_header(**kw: Any) -> WeightsHeader:
    payload = weights_payload()
    fields: dict[str, Any] = dict(version=4096, format="torch-state-dict", nbytes=len(payload),
                                  crc32=zlib.crc32(payload))
    return WeightsHeader(**{**fields, **kw})


def health(**kw: Any) -> Health:
    fields: dict[str, Any] = dict(service="agent-3", uptime_s=3605.5,
                                  rejected={"malformed": 0, "schema": 2, "range": 1, "version": 0},
                                  counters={"slots": 3600, "setpoints": 360, "weights_loaded": 12})
    return Health(**{**fields, **kw})


def weights_payload(nbytes: int = 64 * 1024, seed: int = SEED) -> bytes:
    """Stand-in for a serialized state dict: float32 weights as bytes."""
    return rng(seed).standard_normal(nbytes // 4).astype("<f4").tobytes()


FACTORIES: dict[type[Message], Callable[..., Message]] = {
    RunMeta: run_meta, WorldSlot: world_slot, RunDone: run_done, Collection: collection, SensorSquare: sensor_square,
    UavPose: uav_pose, UrgencyMap: urgency_map, AgentAction: agent_action, AgentTelemetry: agent_telemetry,
    Experience: experience, Allocation: allocation, PolicyReady: policy_ready, WeightsHeader: weights_header,
    Health: health, QueueHandover: queue_handover, PlannerView: planner_view, PlannerExperience: planner_experience,
}
PER_UAV: tuple[type[Message], ...] = tuple(c for c in JSON_MESSAGES if "uav_id" in c.__struct_fields__)
"""Message types about one UAV (they carry `uav_id`)."""


def as_json(msg: Message) -> dict[str, Any]:
    """The JSON object a message travels as."""
    out: dict[str, Any] = json.loads(encode(msg))
    return out


def dumps(obj: Any) -> bytes:
    """JSON bytes of a Python value (NaN and infinities written as the non-JSON NaN / Infinity literals)."""
    return json.dumps(obj, allow_nan=True).encode()
