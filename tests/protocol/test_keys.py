"""protocol.keys: the key space `uavmec/<run>/...`, built and parsed in one place."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.keys import MAX_UAVS, ROOT, UAV_TOPICS, Keys, Topic, agent_service, check_run_id

RUN = "paper-fig5_seed7"


@pytest.fixture
def keys() -> Keys:
    return Keys(RUN)


def test_run_keys(keys: Keys) -> None:
    assert ROOT == "uavmec"
    assert keys.root == f"uavmec/{RUN}"
    assert keys.all == f"uavmec/{RUN}/**"
    assert keys.meta == f"uavmec/{RUN}/meta"
    assert keys.world_slot == f"uavmec/{RUN}/twin/slot"
    assert keys.urgency_map == f"uavmec/{RUN}/twin/map"
    assert keys.done == f"uavmec/{RUN}/twin/done"
    assert keys.alloc == f"uavmec/{RUN}/cloud/alloc"
    assert keys.policy == f"uavmec/{RUN}/cloud/policy"
    assert keys.weights == f"uavmec/{RUN}/cloud/weights"
    assert keys.health("cloud") == f"uavmec/{RUN}/health/cloud"
    assert keys.alive("twin") == f"uavmec/{RUN}/alive/twin"
    assert keys.alive(agent_service(3)) == f"uavmec/{RUN}/alive/agent-3"
    assert keys.alive_all == f"uavmec/{RUN}/alive/*"


def test_every_key_is_distinct(keys: Keys) -> None:
    singles = [keys.meta, keys.world_slot, keys.urgency_map, keys.done, keys.alloc, keys.policy, keys.weights]
    per_uav = [keys.uav(k, t) for k in range(MAX_UAVS) for t in UAV_TOPICS]
    services = [keys.health(s) for s in ("twin", "cloud", "recorder")] + [keys.alive(agent_service(k))
                                                                          for k in range(MAX_UAVS)]
    every = singles + per_uav + services
    assert len(every) == len(set(every))
    assert all(key.startswith(keys.root + "/") for key in every)


@pytest.mark.parametrize("run_id", ["r", "0", "a" * 64, "paper-fig5_seed7", "2026-12-13_0745", "A-Z_a-z_0-9", "-", "_"])
def test_valid_run_ids(run_id: str) -> None:
    assert check_run_id(run_id) == run_id
    assert Keys(run_id).meta == f"uavmec/{run_id}/meta"


@pytest.mark.parametrize("run_id", [
    "", "a" * 65, "a/b", "/a", "a/", "*", "a*", "**", "$", "$*", "a$b", "a b", " a", "a ", "a\tb", "run\n", "\nrun",
    "a?b", "a#b", "a.b", "a:b", "a@b", "é", "ｒｕｎ", "run\x00", "a,b", "a;b", "a\\b",
], ids=repr)
def test_invalid_run_ids_are_rejected(run_id: str) -> None:
    with pytest.raises(ValueError, match="run id"):
        check_run_id(run_id)
    with pytest.raises(ValueError, match="run id"):
        Keys(run_id)


@pytest.mark.parametrize("run_id", [None, 3, b"run", ["run"]], ids=repr)
def test_non_string_run_ids_are_rejected(run_id: Any) -> None:
    with pytest.raises(ValueError):
        Keys(run_id)


def test_keys_are_frozen(keys: Keys) -> None:
    with pytest.raises(AttributeError):
        keys.run_id = "other"  # type: ignore[misc]
    assert Keys(RUN) == keys and hash(Keys(RUN)) == hash(keys)


@pytest.mark.parametrize("topic", UAV_TOPICS)
def test_per_uav_keys(keys: Keys, topic: str) -> None:
    assert keys.uav(0, topic) == f"uavmec/{RUN}/uav/0/{topic}"
    assert keys.uav(8, topic) == f"uavmec/{RUN}/uav/8/{topic}"
    assert keys.uav(MAX_UAVS - 1, topic) == f"uavmec/{RUN}/uav/249/{topic}"


def test_uav_topics() -> None:
    assert UAV_TOPICS == ("collect", "square", "pose", "action", "telemetry", "experience", "planner-experience",
                          "handover")


def test_uav_of_and_topic_of_parse_every_per_uav_key(keys: Keys) -> None:
    for k in range(MAX_UAVS):
        for topic in UAV_TOPICS:
            key = keys.uav(k, topic)
            assert keys.uav_of(key) == k
            assert keys.topic_of(key) == f"uav/*/{topic}"


def test_topic_of_other_keys(keys: Keys) -> None:
    assert keys.topic_of(keys.alloc) == Topic.ALLOC
    assert keys.topic_of(keys.policy) == Topic.POLICY
    assert keys.topic_of(keys.weights) == Topic.WEIGHTS
    assert keys.topic_of(keys.world_slot) == Topic.WORLD_SLOT
    assert keys.topic_of(keys.urgency_map) == Topic.URGENCY_MAP
    assert keys.topic_of(keys.meta) == "meta"
    assert keys.topic_of(keys.health("cloud")) == "health/cloud"
    assert keys.topic_of(keys.alive("agent-4")) == "alive/agent-4"


def test_uav_of_is_none_for_keys_that_are_not_this_runs_uav_keys(keys: Keys) -> None:
    for key in [keys.alloc, keys.meta, keys.health("agent-3"), keys.alive(agent_service(3)), keys.root,
                Keys("other").uav(3, "pose"), f"uavmec/{RUN}x/uav/3/pose", f"uavmec/{RUN}/uav/", "uav/3/pose", ""]:
        assert keys.uav_of(key) is None, key


@pytest.mark.parametrize("part", ["", "*", "**", "-1", "+3", "03", "007", "250", "251", "999", "1000", "1e2", "3.0",
                                  " 3", "3 ", "0x3", "²", "٣", "३", "３", "3\n"], ids=repr)
def test_uav_of_only_reads_indices_uav_writes(keys: Keys, part: str) -> None:
    """Keys arrive from the network: a non-canonical or out-of-range index is not a UAV (and never raises)."""
    assert keys.uav_of(f"{keys.root}/uav/{part}/pose") is None


@settings(max_examples=300, deadline=None)
@given(part=st.text(st.characters(exclude_characters="/"), max_size=6), rest=st.text(max_size=12))
def test_uav_of_never_raises_and_inverts_uav(part: str, rest: str) -> None:
    keys = Keys(RUN)
    k = keys.uav_of(f"{keys.root}/uav/{part}/telemetry")
    assert k is None or keys.uav(k, "telemetry") == f"{keys.root}/uav/{part}/telemetry"
    assert k is None or 0 <= k < MAX_UAVS
    keys.uav_of(f"{keys.root}/uav/{part}{rest}")
    keys.topic_of(f"{keys.root}/uav/{part}{rest}")


@pytest.mark.parametrize("topic", UAV_TOPICS)
def test_wildcard_over_uavs(keys: Keys, topic: str) -> None:
    wild = keys.uav("*", topic)
    assert wild == f"uavmec/{RUN}/uav/*/{topic}"
    assert keys.uav_of(wild) is None
    assert keys.topic_of(wild) == f"uav/*/{topic}"


def test_wildcards_match_the_keys_they_stand_for(keys: Keys) -> None:
    """Checked with Zenoh's own key-expression rules where zenoh is installed."""
    zenoh = pytest.importorskip("zenoh")
    ke = zenoh.KeyExpr
    pose = ke(keys.uav("*", "pose"))
    for k in (0, 8, MAX_UAVS - 1):
        assert pose.intersects(ke(keys.uav(k, "pose")))
        assert not pose.intersects(ke(keys.uav(k, "action")))
        assert ke(keys.all).includes(ke(keys.uav(k, "experience")))
    assert ke(keys.alive_all).includes(ke(keys.alive(agent_service(5))))
    assert not ke(keys.all).intersects(ke(Keys("other").meta))
    for key in (keys.meta, keys.world_slot, keys.alloc, keys.weights, keys.health("twin"), keys.done):
        assert ke(keys.all).includes(ke(key))
        assert str(ke(key)) == key  # already canonical


def test_keys_have_no_key_expression_syntax_in_their_chunks(keys: Keys) -> None:
    concrete = [keys.meta, keys.world_slot, keys.urgency_map, keys.done, keys.alloc, keys.policy, keys.weights,
                keys.health("cloud"), keys.alive("agent-0")] + [keys.uav(k, t) for k in (0, 249) for t in UAV_TOPICS]
    for key in concrete:
        chunks = key.split("/")
        assert all(chunks), key  # no empty chunk: no '//', no leading or trailing '/'
        assert not any(c in key for c in "*$?# \n"), key


@pytest.mark.parametrize("k", [-1, MAX_UAVS, MAX_UAVS + 1, 10**6, True, False, 1.0, "3", "**", None], ids=repr)
def test_out_of_range_uav_ids_are_rejected(keys: Keys, k: Any) -> None:
    with pytest.raises(ValueError, match="UAV index"):
        keys.uav(k, "pose")
    with pytest.raises(ValueError, match="UAV index"):
        agent_service(k)


def test_unknown_uav_topic_is_rejected(keys: Keys) -> None:
    for topic in ("", "Pose", "pose/", "pose/x", "*", "weights", "alloc"):
        with pytest.raises(ValueError, match="topic"):
            keys.uav(0, topic)


def test_agent_service_names() -> None:
    assert agent_service(0) == "agent-0"
    assert agent_service(8) == "agent-8"
    assert agent_service(MAX_UAVS - 1) == "agent-249"
    assert agent_service("*") == "agent-*"  # the wildcard over agents, for liveliness queries


@pytest.mark.parametrize("service", ["", "a/b", "*", "**", "a b", "cloud\n", "x" * 65, "$x"], ids=repr)
def test_invalid_service_names_are_rejected(keys: Keys, service: str) -> None:
    with pytest.raises(ValueError, match="service"):
        keys.health(service)
    with pytest.raises(ValueError, match="service"):
        keys.alive(service)


def test_one_table_says_what_every_topic_carries() -> None:
    from protocol.messages import JSON_MESSAGES, TOPIC_MESSAGES, Health, WeightsHeader, message_of

    # Every topic but the binary weights carries a JSON message; every JSON message has a topic
    # (Health under health/<service>, WeightsHeader inside the weights blob).
    assert set(TOPIC_MESSAGES) == set(Topic) - {Topic.WEIGHTS}
    assert set(TOPIC_MESSAGES.values()) == set(JSON_MESSAGES) - {Health, WeightsHeader}
    assert message_of("health/agent-3") is Health and message_of(Topic.WEIGHTS) is None
    assert message_of("uav/*/nothing") is None and message_of("twin/slot") is TOPIC_MESSAGES[Topic.WORLD_SLOT]
    keys = Keys(RUN)
    for topic in Topic:
        key = keys.uav(4, topic) if topic.startswith("uav/*/") else f"{keys.root}/{topic.value}"
        assert keys.topic_of(key) == topic
    with pytest.raises(ValueError, match="not a per-UAV topic"):
        keys.uav(0, Topic.ALLOC)
