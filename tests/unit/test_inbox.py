"""runtime.bus.Inbox: a Zenoh callback thread can always put into it, even after Ctrl-C hit the reader.

zenoh-python runs each subscriber's callback on a non-daemon Python thread. With a queue.Queue inbox, a
KeyboardInterrupt landing inside the service loop's `get(timeout)` could leave the queue's mutex held; the
callback thread then blocked forever on its next put and the process hung at exit (seen once in CI: `up` told to
stop by SIGTERM printed "interrupted" and never exited)."""

from __future__ import annotations

import signal
import threading
import time

import pytest

from runtime.bus import Inbox


def test_offer_drops_when_full_and_take_returns_in_order() -> None:
    box: Inbox[int] = Inbox(2)
    assert box.offer(1) and box.offer(2)
    assert not box.offer(3)  # full: dropped, the caller counts it
    assert box.take() == 1 and box.take(0.01) == 2
    assert box.take() is None and box.take(0.01) is None and box.empty()


class Interrupt(BaseException):
    pass


@pytest.mark.skipif(threading.current_thread() is not threading.main_thread(), reason="signals need the main thread")
def test_interrupts_inside_take_never_block_the_putting_thread() -> None:
    box: Inbox[int] = Inbox(1000)
    armed = [False]

    def on_alarm(signum: int, frame: object) -> None:
        if armed[0]:
            armed[0] = False
            raise Interrupt

    stop, longest = threading.Event(), [0.0]

    def callback_thread() -> None:
        while not stop.is_set():
            t = time.monotonic()
            box.offer(1)
            longest[0] = max(longest[0], time.monotonic() - t)
            time.sleep(0.0001)

    before = signal.signal(signal.SIGALRM, on_alarm)
    producer = threading.Thread(target=callback_thread, daemon=True)
    producer.start()
    interrupts = 0
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.0007, 0.0007)
        end = time.monotonic() + 4.0
        while time.monotonic() < end and longest[0] < 0.5:
            try:
                armed[0] = True  # armed inside the try: the one Interrupt it allows lands here
                while True:
                    box.take(0.001)
            except Interrupt:
                interrupts += 1
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, before)
        stop.set()
        producer.join(timeout=2)
    assert interrupts > 500, interrupts
    assert longest[0] < 0.5, f"a put waited {longest[0]:.1f} s after {interrupts} interrupts of the reader"
    assert not producer.is_alive(), f"the putting thread is stuck in offer() after {interrupts} interrupts"
