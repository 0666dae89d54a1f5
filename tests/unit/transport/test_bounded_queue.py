"""BoundedQueue and LocalBus subscriptions: bounded by bytes as well as by count."""

import threading
import time

import pytest

from dclpp_dist.transport.bounded_queue import BoundedQueue
from dclpp_dist.transport.keys import Keys
from dclpp_dist.transport.local_bus import LocalBus

K = Keys("r")


def test_a_full_fifo_by_bytes_makes_the_publisher_wait_and_drops_nothing():
    bus = LocalBus(block_timeout_s=10)
    sub = bus.subscribe(K.transitions_all(), capacity=256, max_bytes=1000)
    done = []

    def publish():
        for i in range(3):
            bus.put(K.transitions(1), bytes([i]) * 400)
            done.append(i)

    writer = threading.Thread(target=publish)
    writer.start()
    deadline = time.monotonic() + 5
    while len(done) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.1)
    assert done == [0, 1]  # 800 bytes queued; the third 400 would pass 1000: the put waits
    assert sub.try_recv()[1][0] == 0
    writer.join(5)
    assert done == [0, 1, 2]
    assert [sub.try_recv()[1][0] for _ in range(2)] == [1, 2]
    bus.close()


def test_a_newest_only_ring_drops_its_oldest_to_stay_within_its_bytes():
    bus = LocalBus()
    sub = bus.subscribe(K.status_all(), capacity=4096, newest_only=True, max_bytes=1000)
    for i in range(5):
        bus.put_latest(K.status("actor", i), bytes([i]) * 400)
    assert [sub.try_recv()[1][0] for _ in range(2)] == [3, 4]
    assert sub.try_recv() is None
    bus.close()


def test_one_payload_larger_than_the_budget_passes_alone():
    q = BoundedQueue(capacity=8, max_bytes=10)
    assert q.put(("k", b"x" * 50))
    assert q.queued_bytes == 50
    with pytest.raises(TimeoutError):
        q.put(("k", b"y"), timeout_s=0.05)  # waits for the big one to leave
    assert q.try_get() == ("k", b"x" * 50) and q.queued_bytes == 0
    assert q.put(("k", b"y"), wait=False)


def test_closing_releases_a_waiting_put():
    q = BoundedQueue(capacity=1, max_bytes=100)
    q.put(("k", b"a"))
    results = []
    t = threading.Thread(target=lambda: results.append(q.put(("k", b"b"))))
    t.start()
    time.sleep(0.05)
    q.close()
    t.join(2)
    assert results == [False] and q.try_get() is None
