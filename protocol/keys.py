"""The Zenoh key space of a run, built in one place: `uavmec/<run-id>/...`.

    uavmec/<run>/meta                      RunMeta (also served by a queryable)
    uavmec/<run>/twin/slot                 WorldSlot: the slot clock, gains, urgency
    uavmec/<run>/twin/map                  UrgencyMap (coarse, for viewers and reports)
    uavmec/<run>/twin/planner              PlannerView: what the learned planner reads besides its square
    uavmec/<run>/twin/done                 RunDone: the final books
    uavmec/<run>/uav/<k>/collect           Collection: bits uploaded to UAV k this slot
    uavmec/<run>/uav/<k>/square            SensorSquare: Phi sums of UAV k's observation square
    uavmec/<run>/uav/<k>/pose              UavPose: the flight controller's state
    uavmec/<run>/uav/<k>/action            AgentAction: agent k's path-step decision
    uavmec/<run>/uav/<k>/telemetry         AgentTelemetry: queue, powers, applied decision
    uavmec/<run>/uav/<k>/experience        Experience (o, a, r, o')
    uavmec/<run>/uav/<k>/planner-experience  PlannerExperience (the learned planner's f, a, r, f')
    uavmec/<run>/cloud/alloc               Allocation (f, p, a) for every UAV
    uavmec/<run>/cloud/policy              PolicyReady: which weights act at a path step
    uavmec/<run>/cloud/weights             weight blob (binary)
    uavmec/<run>/health/<service>          Health counters of a service
    uavmec/<run>/alive/<service>           liveliness tokens (twin, cloud, agent-<k>; `clock`: the
                                           twin's slot clock runs, the run is under way)

UAV k is 0-based here (MAVLink system ids are k + 1). Per-UAV keys let the access-control profile
allow an agent to publish only under its own `uav/<k>/`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

ROOT = "uavmec"
_RUN_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")
_SERVICE = re.compile(r"[A-Za-z0-9_-]{1,64}")
_UAV_INDEX = re.compile(r"0|[1-9][0-9]{0,2}")
"""A UAV index as `uav()` writes it: ASCII decimal, no sign, no leading zeros."""
MAX_UAVS = 250


class Topic(StrEnum):
    """A run's topics, relative to its root, with UAV ids as '*' (what `Keys.topic_of` returns).

    The one list of topic names: services route and record by these; protocol.messages.TOPIC_MESSAGES
    says which message each carries.
    """

    META = "meta"
    WORLD_SLOT = "twin/slot"
    URGENCY_MAP = "twin/map"
    PLANNER_VIEW = "twin/planner"
    DONE = "twin/done"
    COLLECT = "uav/*/collect"
    SQUARE = "uav/*/square"
    POSE = "uav/*/pose"
    ACTION = "uav/*/action"
    TELEMETRY = "uav/*/telemetry"
    EXPERIENCE = "uav/*/experience"
    PLANNER_EXPERIENCE = "uav/*/planner-experience"
    HANDOVER = "uav/*/handover"
    ALLOC = "cloud/alloc"
    POLICY = "cloud/policy"
    WEIGHTS = "cloud/weights"

    @property
    def uav_part(self) -> str:
        """The last part of a per-UAV topic ('collect' of 'uav/*/collect')."""
        if not self.startswith("uav/*/"):
            raise ValueError(f"{self.value} is not a per-UAV topic")
        return self.value.removeprefix("uav/*/")

    @property
    def publisher(self) -> Publisher:
        """The service that puts on this topic (an agent: only under its own `uav/<k>/`); the secure
        profile admits no one else's puts."""
        if self in _TWIN_UAV_TOPICS or self is Topic.META or self.startswith("twin/"):
            return "twin"
        return "cloud" if self.startswith("cloud/") else "agent"

    @property
    def put(self) -> bool:
        """Whether the topic is published (put); the handover is only answered (a query)."""
        return self is not Topic.HANDOVER


Publisher = Literal["twin", "cloud", "agent"]
_TWIN_UAV_TOPICS = frozenset({Topic.COLLECT, Topic.SQUARE, Topic.HANDOVER})
"""Per-UAV topics the twin (not the agent) speaks on."""
QUERYABLES: dict[Topic, Publisher] = {Topic.META: "twin", Topic.HANDOVER: "twin", Topic.WEIGHTS: "cloud"}
"""The topics answered by a queryable, and who answers them."""


def check_run_id(run_id: str) -> str:
    """A run id is 1-64 characters of letters, digits, '_' and '-' (no key-expression syntax)."""
    # fullmatch, not match: '$' also matches before a trailing newline, which would let "run\n" through.
    if not isinstance(run_id, str) or not _RUN_ID.fullmatch(run_id):
        raise ValueError(f"invalid run id {run_id!r}: use 1-64 letters, digits, '_' or '-'")
    return run_id


@dataclass(frozen=True)
class Keys:
    """Every key expression of one run."""

    run_id: str

    def __post_init__(self) -> None:
        check_run_id(self.run_id)

    @property
    def root(self) -> str:
        return f"{ROOT}/{self.run_id}"

    @property
    def all(self) -> str:
        """Everything of the run (what a recorder subscribes to)."""
        return f"{self.root}/**"

    @property
    def meta(self) -> str:
        return f"{self.root}/{Topic.META.value}"

    @property
    def world_slot(self) -> str:
        return f"{self.root}/{Topic.WORLD_SLOT.value}"

    @property
    def urgency_map(self) -> str:
        return f"{self.root}/{Topic.URGENCY_MAP.value}"

    @property
    def planner_view(self) -> str:
        return f"{self.root}/{Topic.PLANNER_VIEW.value}"

    @property
    def done(self) -> str:
        return f"{self.root}/{Topic.DONE.value}"

    @property
    def alloc(self) -> str:
        return f"{self.root}/{Topic.ALLOC.value}"

    @property
    def policy(self) -> str:
        return f"{self.root}/{Topic.POLICY.value}"

    @property
    def weights(self) -> str:
        return f"{self.root}/{Topic.WEIGHTS.value}"

    def uav(self, k: int | Literal["*"], topic: Topic | str) -> str:
        """uav/<k>/<topic> for a per-UAV Topic (or its last part, one of UAV_TOPICS); '*' as k: every UAV."""
        name = topic.uav_part if isinstance(topic, Topic) else topic
        if name not in UAV_TOPICS:
            raise ValueError(f"unknown UAV topic {topic!r}")
        return f"{self.root}/uav/{_uav_part(k)}/{name}"

    def health(self, service: str) -> str:
        return f"{self.root}/{health_topic(service)}"

    @property
    def health_all(self) -> str:
        return f"{self.root}/health/*"

    def alive(self, service: str) -> str:
        return f"{self.root}/alive/{_service(service)}"

    @property
    def alive_all(self) -> str:
        return f"{self.root}/alive/*"

    def uav_of(self, key: str) -> int | None:
        """The UAV index in a `uav/<k>/...` key of this run, or None (also for an index `uav()` would not write).

        Keys arrive from the network: only the canonical ASCII form of an index in 0..MAX_UAVS-1 counts
        (str.isdigit would accept '²', on which int() raises, and '٣', which int() reads as 3).
        """
        prefix = f"{self.root}/uav/"
        if not key.startswith(prefix):
            return None
        part = key[len(prefix):].split("/", 1)[0]
        if not _UAV_INDEX.fullmatch(part):
            return None
        k = int(part)
        return k if k < MAX_UAVS else None

    def topic_of(self, key: str) -> str:
        """The key relative to the run root, with UAV ids replaced by '*' ('uav/*/pose', 'cloud/alloc')."""
        rel = key[len(self.root) + 1:] if key.startswith(self.root + "/") else key
        parts = rel.split("/")
        if len(parts) >= 3 and parts[0] == "uav":
            parts[1] = "*"
        return "/".join(parts)


UAV_TOPICS: tuple[str, ...] = tuple(t.uav_part for t in Topic if t.startswith("uav/*/"))
"""The per-UAV topics' last parts: collect, square, pose, action, telemetry, experience, planner-experience,
handover."""


CLOCK = "clock"
"""The twin's liveliness token while its slot clock runs: a cloud that finds it joins a run under way."""


def health_topic(service: str) -> str:
    """The topic of a service's Health counters: health/<service>."""
    return f"health/{_service(service)}"


def agent_service(k: int) -> str:
    """Service name of agent k (liveliness token, health key)."""
    return f"agent-{_uav_part(k)}"


def _uav_part(k: int | Literal["*"]) -> str:
    if k == "*":
        return "*"
    if not isinstance(k, int) or isinstance(k, bool) or not 0 <= k < MAX_UAVS:
        raise ValueError(f"UAV index must be an int in 0..{MAX_UAVS - 1}, got {k!r}")
    return str(k)


def _service(name: str) -> str:
    if not isinstance(name, str) or not _SERVICE.fullmatch(name):
        raise ValueError(f"invalid service name {name!r}")
    return name
