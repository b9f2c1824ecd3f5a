"""Every message that crosses a process boundary: typed, versioned structs with units in their names.

JSON on the wire (msgspec), one JSON Schema per message (`protocol.schema`), which the recorder puts
on its MCAP channels and the contract tests pin. Arrays of one value per UAV are JSON lists; large
grids are little-endian bytes (base64 in JSON) with their shape beside them. Every struct checks
itself on construction and on decode (`__post_init__`): a sender cannot build a bad message and a
receiver never sees one.

Bump a message's `VERSION` when its meaning or required fields change; receivers reject other
versions (`protocol.codec.ProtocolError`, kind "version"). Unknown extra fields are ignored, so
adding an optional field is compatible.
"""

from __future__ import annotations

import math
from typing import Annotated, ClassVar, Literal

import msgspec
import numpy as np
from numpy.typing import NDArray

from core.choices import AllocatorName, PolicyName
from core.kinematics import N_ACTIONS
from protocol.keys import MAX_UAVS, Topic

NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]
NonNegInt = Annotated[int, msgspec.Meta(ge=0)]
UavId = Annotated[int, msgspec.Meta(ge=0, lt=MAX_UAVS)]
Count = Annotated[int, msgspec.Meta(ge=1, le=MAX_UAVS)]
Action = Annotated[int, msgspec.Meta(ge=0, le=8)]
Grid = Annotated[int, msgspec.Meta(ge=1, le=512)]
Share = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
Slot = NonNegInt


class Invalid(ValueError):
    """A message whose values are out of range or inconsistent (raised by __post_init__)."""


class NonFinite(Invalid):
    """A message with a NaN or infinite value, in a field or inside a packed array (`codec` kind "non_finite")."""


class Message(msgspec.Struct, kw_only=True, frozen=True):
    """Base of every message: its schema version travels with it."""

    VERSION: ClassVar[int] = 1
    schema_version: int = 1

    def __post_init__(self) -> None:
        for name in self.__struct_fields__:
            value = getattr(self, name)
            if isinstance(value, float) and not math.isfinite(value):
                raise NonFinite(f"{name} is not finite")
            # Every entry, not only lists whose first entry is a float: [0, nan] must not get through.
            if isinstance(value, list) and any(isinstance(v, float) and not math.isfinite(v) for v in value):
                raise NonFinite(f"{name} has a non-finite entry")
        self.check()

    def check(self) -> None:
        """Cross-field checks of a message type."""


def _same_length(msg: Message, n: int, *names: str) -> None:
    for name in names:
        if len(getattr(msg, name)) != n:
            raise Invalid(f"{name} has {len(getattr(msg, name))} entries, expected {n}")


def pack_array(a: NDArray[np.generic], dtype: str) -> bytes:
    """Little-endian bytes of `a` as `dtype` ('<f8', '<f4')."""
    return np.ascontiguousarray(a, dtype=dtype).tobytes()


def unpack_array(data: bytes, dtype: str, shape: tuple[int, ...]) -> NDArray[np.generic]:
    """Inverse of pack_array; raises Invalid on a size mismatch or a non-finite value."""
    n = int(np.prod(shape))
    size = np.dtype(dtype).itemsize
    if len(data) != n * size:
        raise Invalid(f"array payload has {len(data)} bytes, expected {n * size} for shape {shape}")
    a = np.frombuffer(data, dtype=dtype).reshape(shape)
    if not np.all(np.isfinite(a)):
        raise NonFinite("array payload has a non-finite value")
    return a


# ---------------------------------------------------------------------------------------------
# Run


class RunMeta(Message, frozen=True, kw_only=True):
    """What a run is: published at start and served to late joiners."""

    run_id: str
    uavmec_version: str
    seed: NonNegInt
    uavs: Count
    slots: Annotated[int, msgspec.Meta(ge=1)]
    policy: PolicyName
    alloc: AllocatorName
    mode: Literal["lockstep", "realtime"]
    speed: Annotated[float, msgspec.Meta(gt=0.0)] = 1.0
    learn: bool = True
    model: str = ""
    """--policy learned: the planner model file the agents and the cloud start from ('' for other policies)."""
    model_sha256: str = ""
    """its SHA-256 (hex): a service that finds another file under that name refuses to join."""
    scenario_toml: str
    """the full scenario (core.config), as `save_scenario` writes it."""
    started_unix_ns: NonNegInt


# ---------------------------------------------------------------------------------------------
# Twin -> everyone


class WorldSlot(Message, frozen=True, kw_only=True):
    """The twin ran slot `slot`: the clock, every UAV's channel gain and the world's totals."""

    slot: Slot
    step: NonNegInt
    sim_time_s: NonNeg
    """end of the slot, seconds since the run began."""
    urgency: NonNeg
    """(1/L) sum phi after the slot."""
    gain: list[NonNeg]
    """Gamma_k(t), linear, one per UAV (known before the slot's decision)."""
    uav_x_m: list[float]
    """every UAV's ground position during the slot (its path-step waypoint)."""
    uav_y_m: list[float]
    generated_bits: NonNegInt
    sensor_buffer_bits: NonNegInt
    live: list[bool]
    """which agents the twin counts as live this slot."""

    def check(self) -> None:
        if not 1 <= len(self.gain) <= MAX_UAVS:
            raise Invalid("gain must have 1..250 entries")
        _same_length(self, len(self.gain), "uav_x_m", "uav_y_m", "live")


class RunDone(Message, frozen=True, kw_only=True):
    """The twin finished: the world's books after the final flush of pending arrivals."""

    slots: NonNegInt
    generated_bits: NonNegInt
    sensor_buffer_bits: NonNegInt
    urgency: NonNeg


class Collection(Message, frozen=True, kw_only=True):
    """What UAV `uav_id` received from its sensors in slot `slot`."""

    slot: Slot
    uav_id: UavId
    collected_bits: NonNegInt
    """A_u,k(t)."""
    gain: NonNeg
    """Gamma_k(t)."""
    cloud_distance_m: NonNeg


class SensorSquare(Message, frozen=True, kw_only=True):
    """The sensor data of UAV `uav_id`'s observation square at path step `step` (Alg. 3 input).

    Its size depends on the grid, never on the number of sensors.
    """

    step: NonNegInt
    uav_id: UavId
    centre_x_m: float
    centre_y_m: float
    sight_m: Annotated[float, msgspec.Meta(gt=0.0)]
    grid: Grid
    phi_sum: bytes
    """(grid, grid) float64 little-endian: sum of Phi_l = lam_l phi_l over the sensors in each cell
    (i indexes x, j indexes y)."""
    uav_x_m: list[float]
    """every UAV's ground position (the penalty needs the others')."""
    uav_y_m: list[float]

    def check(self) -> None:
        unpack_array(self.phi_sum, "<f8", (self.grid, self.grid))
        if not 1 <= len(self.uav_x_m) <= MAX_UAVS or self.uav_id >= len(self.uav_x_m):
            raise Invalid("uav_x_m must list every UAV, including uav_id")
        _same_length(self, len(self.uav_x_m), "uav_y_m")

    def phi(self) -> NDArray[np.float64]:
        out: NDArray[np.float64] = unpack_array(self.phi_sum, "<f8", (self.grid, self.grid)).astype(np.float64)
        return out


class QueueHandover(Message, frozen=True, kw_only=True):
    """The twin's answer to an agent that (re)starts: the bits its UAV holds (the queue it last
    reported plus what was delivered to it since) and the first slot it serves. A fresh run: 0, 0."""

    uav_id: UavId
    slot: Slot
    queue_bits: NonNegInt


class UavPose(Message, frozen=True, kw_only=True):
    """Flight-controller state of UAV `uav_id` (what MAVLink telemetry says, on Zenoh)."""

    slot: Slot
    uav_id: UavId
    x_m: float
    y_m: float
    alt_m: NonNeg
    target_x_m: float
    target_y_m: float
    lat_deg: Annotated[float, msgspec.Meta(ge=-90.0, le=90.0)]
    lon_deg: Annotated[float, msgspec.Meta(ge=-180.0, le=180.0)]
    rejected_setpoints: NonNegInt = 0


class UrgencyMap(Message, frozen=True, kw_only=True):
    """Mean staleness phi per cell of a coarse grid over the area (for viewers and reports)."""

    slot: Slot
    cell_m: Annotated[float, msgspec.Meta(gt=0.0)]
    nx: Grid
    ny: Grid
    phi: bytes
    """(nx, ny) float32 little-endian, cell (i, j) = [i cell_m, (i+1) cell_m) x [j cell_m, ...)."""

    def check(self) -> None:
        unpack_array(self.phi, "<f4", (self.nx, self.ny))

    def grid(self) -> NDArray[np.float64]:
        return unpack_array(self.phi, "<f4", (self.nx, self.ny)).astype(np.float64)


class PlannerView(Message, frozen=True, kw_only=True):
    """What the learned coverage planner (`--policy learned`, core.coverage) reads at path step `step`
    besides its square: the coarse staleness map, where every UAV was at the previous path step (its
    momentum), and each UAV's difference reward of the previous path step (its learning signal)."""

    step: NonNegInt
    cell_m: Annotated[float, msgspec.Meta(gt=0.0)]
    nx: Grid
    ny: Grid
    phi: bytes
    """(nx, ny) float64 little-endian: mean staleness phi of the sensors per cell (0 if empty)."""
    prev_x_m: list[float]
    """every UAV's position at the previous path step's decision (empty at step 0)."""
    prev_y_m: list[float]
    reward: list[float]
    """each UAV's difference reward of the previous path step (core.coverage.sole_removal; empty at step 0)."""

    def check(self) -> None:
        unpack_array(self.phi, "<f8", (self.nx, self.ny))
        if len(self.prev_x_m) > MAX_UAVS:
            raise Invalid(f"prev_x_m must have at most {MAX_UAVS} entries")
        _same_length(self, len(self.prev_x_m), "prev_y_m", "reward")

    def grid(self) -> NDArray[np.float64]:
        out: NDArray[np.float64] = unpack_array(self.phi, "<f8", (self.nx, self.ny)).astype(np.float64)
        return out


# ---------------------------------------------------------------------------------------------
# Agent -> twin / cloud


class AgentAction(Message, frozen=True, kw_only=True):
    """Agent `uav_id`'s decision at path step `step` (the MAVLink setpoint carries the same target)."""

    step: NonNegInt
    uav_id: UavId
    action: Action
    target_x_m: float
    target_y_m: float
    epsilon: Share
    weights_version: NonNegInt


class AgentTelemetry(Message, frozen=True, kw_only=True):
    """Agent `uav_id` after serving slot `slot`: its queue and the decision it applied."""

    slot: Slot
    uav_id: UavId
    queue_bits: NonNegInt
    """Q_k(t + 1)."""
    collected_bits: NonNegInt
    """A_u,k(t) the agent received this slot."""
    processed_bits: NonNegInt
    offloaded_bits: NonNegInt
    power_w: NonNeg
    f_hz: NonNeg
    p_w: NonNeg
    share: Share
    action: Action
    weights_version: NonNegInt
    alloc_source: Literal["cloud", "fallback"] = "cloud"
    """'fallback': no allocation arrived in time; the agent applied its safe rule."""
    rejected: dict[str, NonNegInt] = {}
    """count of rejected inputs by kind since the agent started."""


class Experience(Message, frozen=True, kw_only=True):
    """One transition (o, j, rew, o') of agent `uav_id` at path step `step` (MODEL.md §1.9 step 6)."""

    step: NonNegInt
    uav_id: UavId
    action: Action
    reward: NonNeg
    """bits collected over the step / reward_scale_bits."""
    grid: Grid
    obs: bytes
    """(grid, grid) float32 little-endian: the network input o."""
    next_obs: bytes
    """o', likewise."""

    def check(self) -> None:
        unpack_array(self.obs, "<f4", (self.grid, self.grid))
        unpack_array(self.next_obs, "<f4", (self.grid, self.grid))

    def arrays(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        shape = (self.grid, self.grid)
        o = unpack_array(self.obs, "<f4", shape).astype(np.float32)
        return o, unpack_array(self.next_obs, "<f4", shape).astype(np.float32)


class PlannerExperience(Message, frozen=True, kw_only=True):
    """One transition of the learned coverage planner from agent `uav_id`: the features of its 9 actions
    at path step `step`, the action taken, its difference reward, and the features at step + 1."""

    step: NonNegInt
    uav_id: UavId
    action: Action
    reward: float
    """the step's difference reward (PlannerView.reward of step + 1)."""
    n_features: Annotated[int, msgspec.Meta(ge=1, le=64)]
    features: bytes
    """(9, n_features) float32 little-endian: core.coverage.features of the 9 actions."""
    next_features: bytes
    """likewise at step + 1."""

    def check(self) -> None:
        self.arrays()

    def arrays(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        shape = (N_ACTIONS, self.n_features)
        f = unpack_array(self.features, "<f4", shape).astype(np.float32)
        return f, unpack_array(self.next_features, "<f4", shape).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Cloud -> agents


class Allocation(Message, frozen=True, kw_only=True):
    """The cloud's decision for slot `slot`: (f, p, a) per UAV (MODEL.md §1.11)."""

    slot: Slot
    scheme: AllocatorName
    f_hz: list[NonNeg]
    p_w: list[NonNeg]
    share: list[Share]
    live: list[bool]
    """the UAVs the band was shared among (a dead UAV gets share 0)."""
    objective: float

    def check(self) -> None:
        if not 1 <= len(self.f_hz) <= MAX_UAVS:
            raise Invalid("f_hz must have 1..250 entries")
        _same_length(self, len(self.f_hz), "p_w", "share", "live")
        if sum(self.share) > 1.0 + 1e-9:
            raise Invalid(f"shares sum to {sum(self.share)} > 1")


class PolicyReady(Message, frozen=True, kw_only=True):
    """Agents act at path step `step` with weights of version `weights_version` (lock-step)."""

    step: NonNegInt
    weights_version: NonNegInt
    grad_steps: NonNegInt
    loss: float | None = None
    replay_samples: NonNegInt = 0
    epsilon: Share | None = None
    """--policy learned, learning: the exploration rate the agents act with (None: their own schedule)."""


class WeightsHeader(Message, frozen=True, kw_only=True):
    """Header of a weight blob (the binary payload follows it on the wire: `protocol.codec`)."""

    version: NonNegInt
    """the path step at which the cloud published these weights: newer weights have a higher version,
    across cloud restarts too (PolicyReady.grad_steps counts the gradient steps)."""
    format: str
    nbytes: NonNegInt
    crc32: Annotated[int, msgspec.Meta(ge=0, lt=2**32)]
    """zlib.crc32 of the payload."""


# ---------------------------------------------------------------------------------------------
# Every service


class Health(Message, frozen=True, kw_only=True):
    """A service's counters: rejected inputs by kind, and what it has done."""

    service: str
    uptime_s: NonNeg
    rejected: dict[str, NonNegInt]
    counters: dict[str, NonNegInt] = {}


BUS_DROPPED = "bus_dropped"
"""Health counter every service reports: samples its bus dropped because its inbox was full."""


JSON_MESSAGES: tuple[type[Message], ...] = (RunMeta, WorldSlot, RunDone, Collection, SensorSquare, UavPose, UrgencyMap,
                                            AgentAction, AgentTelemetry, Experience, Allocation, PolicyReady,
                                            WeightsHeader, Health, QueueHandover, PlannerView, PlannerExperience)
"""Every JSON message type (one schema file each)."""

TOPIC_MESSAGES: dict[Topic, type[Message]] = {
    Topic.META: RunMeta, Topic.WORLD_SLOT: WorldSlot, Topic.URGENCY_MAP: UrgencyMap, Topic.DONE: RunDone,
    Topic.COLLECT: Collection, Topic.SQUARE: SensorSquare, Topic.POSE: UavPose, Topic.ACTION: AgentAction,
    Topic.TELEMETRY: AgentTelemetry, Topic.EXPERIENCE: Experience, Topic.ALLOC: Allocation,
    Topic.POLICY: PolicyReady, Topic.HANDOVER: QueueHandover, Topic.PLANNER_VIEW: PlannerView,
    Topic.PLANNER_EXPERIENCE: PlannerExperience,
}
"""The message every JSON topic of a run carries (the one topic -> message table). `health/<service>`
carries Health; `cloud/weights` carries a binary blob (WeightsHeader + payload, `protocol.codec`)."""
HEALTH_PREFIX = "health/"


def message_of(topic: str) -> type[Message] | None:
    """The message type a run topic (`Keys.topic_of`) carries; None for the weights and unknown topics."""
    if topic.startswith(HEALTH_PREFIX):
        return Health
    try:
        return TOPIC_MESSAGES.get(Topic(topic))
    except ValueError:
        return None
