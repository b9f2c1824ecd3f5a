"""Bit accounting across the whole model: every generated bit is in exactly one place."""

from __future__ import annotations

from typing import NamedTuple


class Books(NamedTuple):
    """The four places a generated bit can be, and the total generated (all int, bits)."""

    generated_bits: int
    sensor_buffer_bits: int
    queue_bits: int
    processed_bits: int
    offloaded_bits: int

    @property
    def imbalance_bits(self) -> int:
        """generated - (sensor buffers + queues + processed + offloaded); 0 when nothing is lost."""
        return self.generated_bits - (self.sensor_buffer_bits + self.queue_bits + self.processed_bits
                                      + self.offloaded_bits)

    @property
    def balanced(self) -> bool:
        return self.imbalance_bits == 0
