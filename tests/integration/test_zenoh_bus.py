"""ZenohBus over real Zenoh sessions on tcp/127.0.0.1: one peer (the learner), two clients."""

import json
import multiprocessing
import os
import signal
import threading
import time

import pytest

from dclpp_dist.transport.bus import BusClosed
from dclpp_dist.transport.keys import Keys
from dclpp_dist.transport.zenoh_bus import ZenohBus, make_config
from tests.runtime_helpers import wait_until

K = Keys("itest")


@pytest.fixture
def endpoint(free_port):
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def net(endpoint):
    """(peer, client1, client2) connected through the peer; all closed afterwards."""
    opened = []
    try:
        opened.append(ZenohBus.open("peer", listen=[endpoint]))
        for _ in range(2):
            opened.append(ZenohBus.open("client", connect=[endpoint], connect_timeout_ms=5000))
        yield tuple(opened)
    finally:
        for bus in reversed(opened):
            bus.close()


def test_has_every_method_of_the_protocols():
    import inspect

    from dclpp_dist.transport import bus as protocol
    from dclpp_dist.transport import zenoh_bus

    pairs = [
        (protocol.Bus, ZenohBus),
        (protocol.Subscription, zenoh_bus.ZenohSubscription),
        (protocol.AliveWatcher, zenoh_bus.ZenohAliveWatcher),
    ]
    for proto, impl in pairs:
        for name, _fn in inspect.getmembers(proto, inspect.isfunction):
            if not name.startswith("_"):
                assert callable(getattr(impl, name, None)), (impl, name)


def test_config_is_safe_and_a_file_passes_through(tmp_path):
    c = make_config("peer", listen=["tcp/127.0.0.1:7000"])
    get = lambda key: json.loads(c.get_json(key))  # noqa: E731
    assert get("listen/endpoints") == ["tcp/127.0.0.1:7000"]
    assert get("scouting/multicast/enabled") is False
    assert get("transport/shared_memory/enabled") is False
    assert get("transport/link/tx/queue/congestion_control/block/wait_before_close") == 20_000_000
    assert json.loads(make_config("peer").get_json("listen/endpoints")) == []
    client = make_config("client", connect=["tcp/127.0.0.1:7000"])
    assert json.loads(client.get_json("connect/timeout_ms")) == -1

    path = tmp_path / "zenoh.json5"
    path.write_text("""{
      // a user's file: its settings win over our safety defaults
      transport: { shared_memory: { enabled: true },
                   link: { tx: { queue: { congestion_control: { block: {
                     wait_before_close: 1234000 } } } } } },
      connect: { endpoints: ["tcp/127.0.0.1:7001"] },
    }""")
    c = make_config("client", config_file=str(path))
    assert get("scouting/multicast/enabled") is False
    assert get("listen/endpoints") == []
    assert json.loads(c.get_json("transport/shared_memory/enabled")) is True
    assert (
        json.loads(c.get_json("transport/link/tx/queue/congestion_control/block/wait_before_close"))
        == 1234000
    )
    assert json.loads(c.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7001"]
    assert json.loads(c.get_json("mode")) == "client"
    path.write_text(
        "{ scouting: { multicast: { enabled: true } }, /* shared_memory: { enabled: true } */ }"
    )
    c = make_config("peer", config_file=str(path))
    assert get("scouting/multicast/enabled") is True  # the file's choice
    assert get("transport/shared_memory/enabled") is False  # a comment sets nothing


def test_put_and_subscribe_both_ways(net):
    peer, c1, c2 = net
    chunks = peer.subscribe(K.transitions_all(), capacity=16)
    weights1 = c1.subscribe(K.weights(), capacity=1, newest_only=True)
    weights2 = c2.subscribe(K.weights(), capacity=1, newest_only=True)
    assert wait_until(lambda: c1.has_subscribers(K.transitions(1)), 2.0)
    assert wait_until(lambda: peer.has_subscribers(K.weights()), 2.0)
    c1.put(K.transitions(1), b"chunk-1")
    c2.put(K.transitions(2), b"chunk-2")
    got = {chunks.recv(2.0), chunks.recv(2.0)}
    assert got == {(K.transitions(1), b"chunk-1"), (K.transitions(2), b"chunk-2")}
    for version in range(3):
        peer.put_latest(K.weights(), b"w%d" % version)
    time.sleep(0.2)
    assert weights1.recv(2.0) == (K.weights(), b"w2")  # newest only
    assert weights2.recv(2.0) == (K.weights(), b"w2")
    assert weights1.try_recv() is None and chunks.try_recv() is None


def test_block_delivers_every_message_to_a_slow_reader(net):
    peer, c1, _ = net
    n, size = 2000, 20_000
    sub = peer.subscribe(K.transitions_all(), capacity=4)
    assert wait_until(lambda: c1.has_subscribers(K.transitions(1)), 2.0)
    received = []

    def consume():
        time.sleep(0.3)  # stalled reader: the publisher has to wait, not drop
        deadline = time.monotonic() + 30
        while len(received) < n and time.monotonic() < deadline:
            item = sub.recv(0.5)
            if item is not None:
                received.append(int.from_bytes(item[1][:4], "little"))

    reader = threading.Thread(target=consume)
    reader.start()
    body = bytes(size - 4)
    start = time.monotonic()
    for i in range(n):
        c1.put(K.transitions(1), i.to_bytes(4, "little") + body)
    put_s = time.monotonic() - start
    reader.join(35)
    assert received == list(range(n))
    assert put_s > 0.2  # 40 MB outgrow every buffer: the publisher waited for the reader


def test_queryable_serves_the_latest(net):
    peer, c1, c2 = net
    latest = {"frame": None}
    handle = peer.serve(K.weights_latest(), lambda: latest["frame"])
    time.sleep(0.1)
    assert c1.query(K.weights_latest(), 1.0) is None  # nothing yet: an empty answer, not a wait
    latest["frame"] = b"x" * 2_000_000
    start = time.monotonic()
    assert c1.query(K.weights_latest(), 2.0) == latest["frame"]
    assert time.monotonic() - start < 1.0
    assert c2.query(K.weights_latest(), 2.0) == latest["frame"]
    handle.close()
    time.sleep(0.1)
    start = time.monotonic()
    assert c1.query(K.weights_latest(), 0.3) is None
    assert time.monotonic() - start < 1.5


def test_liveliness_follows_a_client_session(net, endpoint):
    peer, c1, c2 = net
    watcher = peer.watch_alive(K.alive_all())
    token = c1.declare_alive(K.alive("actor", 1))
    assert wait_until(lambda: watcher.alive() == {K.alive("actor", 1)}, 1.0)
    late = c2.watch_alive(K.alive_all())  # initial members come with the watcher
    assert late.alive() == {K.alive("actor", 1)}
    token.close()
    assert wait_until(lambda: watcher.alive() == set(), 1.0)
    third = ZenohBus.open("client", connect=[endpoint], connect_timeout_ms=5000)
    try:
        third.declare_alive(K.alive("actor", 3))
        assert wait_until(lambda: watcher.alive() == {K.alive("actor", 3)}, 1.0)
        assert wait_until(lambda: late.alive() == {K.alive("actor", 3)}, 1.0)
    finally:
        closed_at = time.monotonic()
        third.close()
    assert wait_until(lambda: watcher.alive() == set(), 1.0)
    assert time.monotonic() - closed_at < 1.0
    assert wait_until(lambda: late.alive() == set(), 1.0)
    late.close()
    watcher.close()


def _alive_child(endpoint, key, ready):
    bus = ZenohBus.open("client", connect=[endpoint], connect_timeout_ms=10_000)
    bus.declare_alive(key)
    ready.set()
    time.sleep(60)  # killed long before
    bus.close()


def test_liveliness_drops_when_a_child_is_killed(net, endpoint):
    peer = net[0]
    watcher = peer.watch_alive(K.alive_all())
    ctx = multiprocessing.get_context("spawn")  # never fork a process that opened a session
    ready = ctx.Event()
    child = ctx.Process(
        target=_alive_child, args=(endpoint, K.alive("actor", 7), ready), daemon=True
    )
    child.start()
    try:
        assert ready.wait(30)
        assert wait_until(lambda: watcher.alive() == {K.alive("actor", 7)}, 1.0)
        killed_at = time.monotonic()
        os.kill(child.pid, signal.SIGKILL)
        assert wait_until(lambda: watcher.alive() == set(), 1.0)
        assert time.monotonic() - killed_at < 1.0
    finally:
        if child.is_alive():
            child.kill()
        child.join(10)
        watcher.close()


def test_client_to_client_through_the_peer(net):
    _, c1, c2 = net
    status = c2.subscribe(K.status_all(), capacity=8, newest_only=True)
    assert wait_until(lambda: c1.has_subscribers(K.status("actor", 1)), 2.0)
    c1.put_latest(K.status("actor", 1), b'{"env_steps": 5}')
    assert status.recv(2.0) == (K.status("actor", 1), b'{"env_steps": 5}')


def test_client_started_before_the_peer(endpoint):
    opened = {}

    def open_client():
        opened["client"] = ZenohBus.open("client", connect=[endpoint], connect_timeout_ms=15_000)

    opener = threading.Thread(target=open_client)
    opener.start()
    time.sleep(0.5)
    assert "client" not in opened  # still retrying: nobody listens yet
    peer = ZenohBus.open("peer", listen=[endpoint])
    try:
        opener.join(15)
        client = opened["client"]
        sub = peer.subscribe(K.transitions_all(), capacity=4)
        assert wait_until(lambda: client.has_subscribers(K.transitions(0)), 2.0)
        client.put(K.transitions(0), b"late")
        assert sub.recv(2.0) == (K.transitions(0), b"late")
    finally:
        if "client" in opened:
            opened["client"].close()
        peer.close()


def test_closed_bus_refuses_work(endpoint):
    bus = ZenohBus.open("peer", listen=[endpoint])
    sub = bus.subscribe(K.control(), capacity=2)
    bus.close()
    bus.close()
    assert sub.try_recv() is None and sub.recv(0.01) is None
    for call in (
        lambda: bus.put(K.control(), b"x"),
        lambda: bus.subscribe(K.control(), 1),
        lambda: bus.declare_alive(K.alive("actor", 0)),
        lambda: bus.query(K.weights_latest(), 0.1),
    ):
        with pytest.raises(BusClosed):
            call()


def test_transport_bench_counts_every_chunk(capsys):
    import argparse

    from dclpp_dist.benchmarks import transport

    assert transport.run(argparse.Namespace(seconds=0.3, chunk=5)) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["lost"] == 0 and result["rejected"] == 0 and result["shared_memory"] is False
    assert result["chunks_received"] == result["chunks_sent"] > 0
    assert result["chunk_transitions"] == 5 and result["transitions_per_s"] > 0


def test_bad_endpoint_is_a_bus_error():
    from dclpp_dist.transport.bus import BusError

    with pytest.raises(BusError, match="bad connect endpoint"):
        make_config("client", connect=["nonsense"])
    with pytest.raises(BusError, match="bad listen endpoint"):
        make_config("peer", listen=["127.0.0.1:7447"])


def test_file_connect_endpoints(tmp_path):
    from dclpp_dist.transport.bus import BusError
    from dclpp_dist.transport.zenoh_bus import file_connect_endpoints

    path = tmp_path / "c.json5"
    path.write_text('{ connect: { endpoints: ["tls/127.0.0.1:7447"] } }')
    assert file_connect_endpoints(str(path)) == ["tls/127.0.0.1:7447"]
    path.write_text('{ connect: { endpoints: { client: ["tcp/10.0.0.1:7447"], peer: [] } } }')
    assert file_connect_endpoints(str(path)) == ["tcp/10.0.0.1:7447"]
    path.write_text("{ mode: 'client' }")
    assert file_connect_endpoints(str(path)) == []
    with pytest.raises(BusError, match="cannot read zenoh config"):
        file_connect_endpoints(str(tmp_path / "missing.json5"))


def _alive_peer(endpoint, key, ready):
    bus = ZenohBus.open("peer", listen=[endpoint])
    bus.declare_alive(key)
    ready.set()
    time.sleep(60)  # killed long before
    bus.close()


def test_a_client_sees_the_token_of_its_killed_peer_go(endpoint):
    """Regression: a client that learnt the learner's token only from a liveliness get kept it
    forever after the learner was killed (Zenoh withdraws only tokens it got as declarations)."""
    ctx = multiprocessing.get_context("spawn")
    ready = ctx.Event()
    child = ctx.Process(
        target=_alive_peer, args=(endpoint, K.alive("learner", 0), ready), daemon=True
    )
    child.start()
    client = None
    try:
        assert ready.wait(30)
        client = ZenohBus.open("client", connect=[endpoint], connect_timeout_ms=5000)
        watcher = client.watch_alive(K.alive("learner", 0))
        assert watcher.alive() == {K.alive("learner", 0)}
        killed_at = time.monotonic()
        os.kill(child.pid, signal.SIGKILL)
        assert wait_until(lambda: watcher.alive() == set(), 2.0)
        assert time.monotonic() - killed_at < 2.0
    finally:
        if child.is_alive():
            child.kill()
        child.join(10)
        if client is not None:
            client.close()


def test_a_subscription_holds_at_most_its_bytes_and_loses_nothing(net):
    peer, c1, _ = net
    n, size = 60, 1_000_000
    sub = peer.subscribe(K.transitions_all(), capacity=256, max_bytes=3 * size)
    assert wait_until(lambda: c1.has_subscribers(K.transitions(1)), 2.0)
    sent = []

    def publish():
        body = bytes(size - 4)
        for i in range(n):
            c1.put(K.transitions(1), i.to_bytes(4, "little") + body)
            sent.append(i)

    writer = threading.Thread(target=publish, daemon=True)
    writer.start()
    time.sleep(2.0)  # nobody reads: the publisher waits once the links' buffers are full too
    # A FifoChannel(256) took every frame (256 MB could wait); 3 MB wait here, plus what
    # Zenoh's and TCP's link buffers hold (~20 frames of 1 MB on loopback).
    assert len(sent) < n
    assert sub._queue.queued_bytes <= 3 * size
    received = []
    deadline = time.monotonic() + 30
    while len(received) < n and time.monotonic() < deadline:
        item = sub.recv(0.5)
        if item is not None:
            received.append(int.from_bytes(item[1][:4], "little"))
    writer.join(5)
    assert received == list(range(n))
