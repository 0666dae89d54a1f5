import threading
import time

import pytest

from dclpp_dist.transport.bus import BusClosed
from dclpp_dist.transport.keys import Keys
from dclpp_dist.transport.local_bus import LocalBus

K = Keys("r")


def test_has_every_method_of_the_protocols():
    import inspect

    from dclpp_dist.transport import bus as protocol
    from dclpp_dist.transport import local_bus

    pairs = [
        (protocol.Bus, LocalBus),
        (protocol.Subscription, local_bus.LocalSubscription),
        (protocol.AliveWatcher, local_bus.LocalAliveWatcher),
    ]
    for proto, impl in pairs:
        for name, _fn in inspect.getmembers(proto, inspect.isfunction):
            if not name.startswith("_"):
                assert callable(getattr(impl, name, None)), (impl, name)


def test_put_reaches_matching_subscribers_of_every_session():
    learner = LocalBus()
    actor = learner.connect()
    chunks = learner.subscribe(K.transitions_all(), capacity=8)
    status = actor.subscribe(K.status_all(), capacity=8, newest_only=True)
    actor.put(K.transitions(1), b"a")
    actor.put(K.transitions(2), bytearray(b"b"))
    actor.put(K.weights(), b"not for them")
    learner.put_latest(K.status("learner", 0), b"s")
    assert chunks.try_recv() == (K.transitions(1), b"a")
    item = chunks.try_recv()
    assert item == (K.transitions(2), b"b") and type(item[1]) is bytes
    assert chunks.try_recv() is None
    assert status.try_recv() == (K.status("learner", 0), b"s")
    assert learner.has_subscribers(K.transitions(5)) and not learner.has_subscribers(K.control())


def test_newest_only_keeps_the_newest():
    bus = LocalBus()
    sub = bus.subscribe(K.weights(), capacity=2, newest_only=True)
    for i in range(5):
        bus.put(K.weights(), bytes([i]))
    assert [sub.try_recv()[1] for _ in range(2)] == [b"\x03", b"\x04"]


def test_fifo_put_blocks_until_drained_and_put_latest_drops():
    bus = LocalBus()
    sub = bus.subscribe(K.transitions_all(), capacity=2)
    bus.put(K.transitions(0), b"0")
    bus.put(K.transitions(0), b"1")
    bus.put_latest(K.transitions(0), b"dropped")
    done = threading.Event()

    def producer():
        bus.put(K.transitions(0), b"2")
        done.set()

    t = threading.Thread(target=producer)
    t.start()
    assert not done.wait(0.1)  # blocked: the subscription is full
    assert sub.try_recv()[1] == b"0"
    assert done.wait(2.0)
    t.join(2.0)
    assert [sub.try_recv()[1], sub.try_recv()[1], sub.try_recv()] == [b"1", b"2", None]


def test_stalled_subscriber_times_out_instead_of_hanging():
    bus = LocalBus(block_timeout_s=0.05)
    bus.subscribe(K.transitions_all(), capacity=1)
    bus.put(K.transitions(0), b"0")
    with pytest.raises(TimeoutError):
        bus.put(K.transitions(0), b"1")


def test_recv_waits_for_data_or_times_out():
    bus = LocalBus()
    sub = bus.subscribe(K.control(), capacity=1)
    start = time.monotonic()
    assert sub.recv(0.05) is None and time.monotonic() - start >= 0.04
    threading.Timer(0.05, bus.put, (K.control(), b"c")).start()
    assert sub.recv(2.0) == (K.control(), b"c")


def test_query_serves_the_current_value():
    learner = LocalBus()
    actor = learner.connect()
    latest = {"frame": None}
    handle = learner.serve(K.weights_latest(), lambda: latest["frame"])
    assert actor.query(K.weights_latest(), 0.1) is None
    latest["frame"] = b"w1"
    assert actor.query(K.weights_latest(), 0.1) == b"w1"
    handle.close()
    assert actor.query(K.weights_latest(), 0.1) is None


def test_liveliness_follows_tokens_and_sessions():
    learner = LocalBus()
    actor1, actor2 = learner.connect(), learner.connect()
    watcher = learner.watch_alive(K.alive_all())
    t1 = actor1.declare_alive(K.alive("actor", 1))
    actor2.declare_alive(K.alive("actor", 2))
    assert watcher.alive() == {K.alive("actor", 1), K.alive("actor", 2)}
    t1.close()
    assert watcher.alive() == {K.alive("actor", 2)}
    actor2.close()
    assert watcher.alive() == set()


def test_close_withdraws_only_this_session():
    learner = LocalBus()
    actor = learner.connect()
    sub = learner.subscribe(K.transitions_all(), capacity=4)
    actor_sub = actor.subscribe(K.weights(), capacity=4)
    actor.close()
    actor.close()  # idempotent
    with pytest.raises(BusClosed):
        actor.put(K.transitions(0), b"x")
    assert actor_sub.try_recv() is None and actor_sub.recv(0.01) is None
    learner.put(K.weights(), b"w")  # nobody listens: must not block
    learner.put(K.transitions(0), b"x")
    assert sub.try_recv() == (K.transitions(0), b"x")


def test_close_wakes_a_blocked_publisher():
    bus = LocalBus()
    sub = bus.subscribe(K.transitions_all(), capacity=1)
    bus.put(K.transitions(0), b"0")
    t = threading.Thread(target=bus.put, args=(K.transitions(0), b"1"))
    t.start()
    time.sleep(0.05)
    sub.close()
    t.join(2.0)
    assert not t.is_alive()
