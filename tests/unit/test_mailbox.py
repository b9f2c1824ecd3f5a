"""uavmec.mailbox: what a service's inbox files, and what it refuses (counted by kind on the bus).

A real Bus (a Zenoh session on no endpoint); samples are handed to `Mailbox.file` as they come
out of the inbox.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from protocol.codec import encode, encode_weights
from protocol.keys import Keys, Topic
from protocol.messages import Collection, Message
from runtime.bus import Bus, Endpoints, Inbound
from runtime.mailbox import Mailbox

KEYS = Keys("mailbox-test")
TOPIC = Topic.COLLECT


@pytest.fixture
def bus() -> Iterator[Bus]:
    with Bus(KEYS, Endpoints(), "test") as b:
        yield b


def collection(slot: int, bits: int, uav: int = 0) -> Inbound:
    msg: Message = Collection(slot=slot, uav_id=uav, collected_bits=bits, gain=1.0, cloud_distance_m=10.0)
    return Inbound(KEYS.uav(uav, "collect"), encode(msg))


def weights(version: int) -> Inbound:
    return Inbound(KEYS.weights, encode_weights(version, bytes([version]) * 8, "raw"))


def counting(bus: Bus) -> tuple[Mailbox, dict[int, int]]:
    """A mailbox whose hook adds up the collected bits per slot, as an agent's reward does."""
    mail = Mailbox(bus, {TOPIC: "slot"}, uavs=2)
    bits: dict[int, int] = {}

    def on_message(topic: str, msg: Message) -> None:
        assert isinstance(msg, Collection)
        bits[msg.slot] = bits.get(msg.slot, 0) + msg.collected_bits

    mail.on_message = on_message
    return mail, bits


def test_a_repeat_is_a_duplicate_until_done_with_then_stale(bus: Bus) -> None:
    mail, bits = counting(bus)
    mail.file(collection(4, 100))
    mail.file(collection(4, 100))  # still in the box
    assert bus.rejected == {"duplicate": 1}
    assert mail.take(TOPIC, 4, 0).collected_bits == 100 and mail.get(TOPIC, 4, 0) is None
    # Taken but not done with (the agent waits for the slot's allocation): filed again, the hook
    # would count the slot's bits twice.
    mail.file(collection(4, 100))
    assert bus.rejected == {"duplicate": 2} and bits == {4: 100} and mail.get(TOPIC, 4, 0) is None
    mail.file(collection(4, 100, uav=1))  # another UAV's entry of the slot is new
    assert bits == {4: 200}
    mail.done_with(TOPIC, 4)
    mail.file(collection(4, 100))
    mail.file(collection(3, 100))
    assert bus.rejected == {"duplicate": 2, "stale": 2} and bits == {4: 200}
    assert mail.taken[TOPIC] == set()  # done with: forgotten
    mail.file(collection(5, 7))
    assert bits == {4: 200, 5: 7} and mail.take(TOPIC, 5, 0).collected_bits == 7


def test_taking_what_is_not_there_remembers_nothing(bus: Bus) -> None:
    mail, bits = counting(bus)
    assert mail.take(TOPIC, 2, 0) is None
    mail.file(collection(2, 5))
    assert bits == {2: 5} and not bus.rejected


def test_weights_older_or_repeated_are_refused(bus: Bus) -> None:
    mail = Mailbox(bus, {}, uavs=1)
    mail.file(weights(0))
    mail.file(weights(3))
    assert mail.weights is not None and mail.weights.header.version == 3 and bytes(mail.weights.payload) == b"\x03" * 8
    mail.file(weights(3))
    mail.file(weights(0))
    mail.file(weights(2))
    assert bus.rejected == {"duplicate": 1, "stale": 2} and mail.weights.header.version == 3
    mail.file(weights(4))
    assert mail.weights.header.version == 4 and sum(bus.rejected.values()) == 3


def test_weights_fetched_another_way_are_kept(bus: Bus) -> None:
    """An agent asks for the current weights at start; the broadcast of an older version that was
    on its way meanwhile is no refusal (the cloud sent it once), and replaces nothing."""
    mail = Mailbox(bus, {}, uavs=1)
    mail.file(weights(6))
    fetched = mail.weights
    fresh = Mailbox(bus, {}, uavs=1)
    fresh.weights = fetched
    fresh.file(weights(5))
    assert fresh.weights is fetched and not bus.rejected
    fresh.file(weights(5))
    assert bus.rejected == {"duplicate": 1}
