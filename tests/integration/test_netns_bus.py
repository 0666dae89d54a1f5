"""A Zenoh peer and a client on two network namespaces, a 10 s partition, and recovery.

The peer ("learner") listens on the learner namespace's veth address; the client ("actor") in
the other namespace streams sequence-numbered messages with `put` (reliable, BLOCK) at 50/s.
The link is cut with a blackhole qdisc on both ends (silent loss, links stay up) for 10 s, then
healed.

Observed with eclipse-zenoh 1.10.2 (lease 10 s, 4 keep-alives per lease), 50 msgs/s:
- 10 s silent cut: the session is NOT kept. The client gives up on the link at ~9.5 s (no
  subscriber matches, the learner's token goes), the peer at ~10.0 s (the actor's token goes).
  Both processes live on; the client's retry (<= 1 s period) reconnects 0.4-0.8 s after the
  heal, tokens and subscriptions come back by themselves on the same ZenohBus objects, and the
  stream resumes. Everything put from the cut to the reconnection is lost (~10.5 s of messages,
  including those queued before the link was dropped): one gap in the sequence numbers, no
  duplicate, no reordering; `put` never raised and never blocked. Same with the link set down.
- 15 s cut: the same; reconnection ~1.6 s after the heal.
- 5 s cut (shorter than the lease): the session IS kept, nothing is lost; the queued messages
  arrive after the heal (~3 s later with silent loss, TCP's retransmission back-off; ~0.1 s
  when the link was set down and up).

The test passes in either regime (kept or re-established); it prints what happened.
"""

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests import netns
from tests.runtime_helpers import wait_until

REPO = Path(__file__).resolve().parents[2]
CUT_S = 10.0
RATE_HZ = 50

LEARNER = r"""
import json, signal, sys, time
from dclpp_dist.transport.keys import Keys
from dclpp_dist.transport.zenoh_bus import ZenohBus

endpoint, run_s = sys.argv[1], float(sys.argv[2])
K = Keys("netns")
stop = []
signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
def emit(**kw):
    print(json.dumps({"t": time.time(), **kw}), flush=True)
bus = ZenohBus.open("peer", listen=[endpoint])
sub = bus.subscribe(K.transitions_all(), capacity=4096)
watch = bus.watch_alive(K.alive_all())
bus.declare_alive(K.alive("learner", 0))
emit(ev="ready")
alive, end = set(), time.monotonic() + run_s
while not stop and time.monotonic() < end:
    item = sub.recv(timeout_s=0.02)
    while item is not None:
        emit(ev="msg", seq=json.loads(item[1])["seq"])
        item = sub.try_recv()
    if watch.alive() != alive:
        alive = watch.alive()
        emit(ev="alive", keys=sorted(alive))
bus.close()
emit(ev="bye")
"""

ACTOR = r"""
import json, signal, sys, time
from dclpp_dist.transport.keys import Keys
from dclpp_dist.transport.zenoh_bus import ZenohBus

endpoint, run_s, rate = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
K = Keys("netns")
stop = []
signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
def emit(**kw):
    print(json.dumps({"t": time.time(), **kw}), flush=True)
bus = ZenohBus.open("client", connect=[endpoint])  # retries until the learner is reachable
bus.declare_alive(K.alive("actor", 0))
watch = bus.watch_alive(K.alive("learner", 0))
emit(ev="ready")
seq, matching, alive, end = 0, None, None, time.monotonic() + run_s
while not stop and time.monotonic() < end:
    started = time.monotonic()
    bus.put(K.transitions(0), json.dumps({"seq": seq}).encode())
    took = time.monotonic() - started
    if took > 0.1:
        emit(ev="put_blocked", seq=seq, s=round(took, 3))
    if seq % 50 == 0:
        emit(ev="sent", seq=seq)
    seq += 1
    now_matching, now_alive = bus.has_subscribers(K.transitions(0)), bool(watch.alive())
    if (now_matching, now_alive) != (matching, alive):
        matching, alive = now_matching, now_alive
        emit(ev="link", seq=seq, matching=matching, learner_alive=alive)
    time.sleep(max(0.0, 1.0 / rate - (time.monotonic() - started)))
emit(ev="sent", seq=seq - 1)
bus.close()
emit(ev="bye")
"""


class Proc:
    """A script run inside a namespace; its JSON-line events collected by a reader thread."""

    def __init__(self, argv):
        self.events = []
        self.proc = subprocess.Popen(
            argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            try:
                self.events.append(json.loads(line))
            except ValueError:
                pass

    def of(self, ev):
        return [e for e in list(self.events) if e["ev"] == ev]

    def stop(self, timeout_s=10):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(timeout=5)
        err = self.proc.stderr.read()
        self.proc.stdout.close()
        self.proc.stderr.close()
        return err


@pytest.fixture
def hosts():
    ok, why = netns.netns_available()
    if not ok:
        pytest.skip(why)
    with netns.two_hosts() as pair:
        yield pair


def run_script(hosts, ns, source, *args):
    argv = hosts.exec_argv(ns, [sys.executable, "-c", source, *map(str, args)])
    return Proc(argv)


def test_two_hosts_cut_heal_and_teardown_even_on_failure():
    ok, why = netns.netns_available()
    if not ok:
        pytest.skip(why)
    listen = (
        "import socket, time\n"
        "s = socket.socket(); s.bind((__import__('sys').argv[1], 7447)); s.listen(8)\n"
        "time.sleep(60)\n"
    )
    with pytest.raises(RuntimeError, match="test failed here"):
        with netns.two_hosts() as pair:
            made = (pair.learner_ns, pair.actor_ns)
            server = subprocess.Popen(
                pair.exec_argv(pair.learner_ns, [sys.executable, "-c", listen, pair.learner_ip])
            )
            assert wait_until(lambda: pair.can_connect(pair.actor_ns, pair.learner_ip, 7447), 10)
            for how in ("drop", "down"):
                pair.cut(how)
                assert pair.is_cut
                assert not pair.can_connect(pair.actor_ns, pair.learner_ip, 7447, timeout_s=0.5)
                pair.heal()
                assert pair.can_connect(pair.actor_ns, pair.learner_ip, 7447)
            pair.cut()
            raise RuntimeError("test failed here")
    assert server.wait(timeout=10) == -signal.SIGKILL  # left inside: killed on the way out
    names = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert not any(ns in names.split() for ns in made)


@pytest.mark.slow
def test_stream_survives_a_10s_partition(hosts):
    endpoint = hosts.endpoint(7447)
    learner = run_script(hosts, hosts.learner_ns, LEARNER, endpoint, 60)
    actor = run_script(hosts, hosts.actor_ns, ACTOR, endpoint, 60, RATE_HZ)
    try:
        assert wait_until(lambda: len(learner.of("msg")) >= 25, 20), "no stream before the cut"
        hosts.cut()
        cut_at = time.time()
        time.sleep(CUT_S)
        hosts.heal()
        healed_at = time.time()
        assert wait_until(lambda: any(e["t"] > healed_at for e in learner.of("msg")), 20), (
            "the stream did not resume within 20 s of the heal"
        )
        time.sleep(1.0)
        assert learner.proc.poll() is None and actor.proc.poll() is None, "a process died"
    finally:
        learner_err, actor_err = learner.stop(), actor.stop()

    seqs = [e["seq"] for e in learner.of("msg")]
    assert seqs == sorted(set(seqs)), "duplicated or reordered messages"
    before = [e for e in learner.of("msg") if e["t"] < cut_at]
    after = [e for e in learner.of("msg") if e["t"] > healed_at]
    missing = sorted(set(range(seqs[0], seqs[-1] + 1)) - set(seqs))
    gaps = sum(1 for a, b in zip(seqs, seqs[1:]) if b > a + 1)
    actor_token = "dclpp/netns/alive/actor/0"
    alive = [
        (round(e["t"] - cut_at, 1), actor_token in e["keys"])
        for e in learner.of("alive")
        if e["t"] > cut_at
    ]
    session_lost = any(not present for _, present in alive)
    summary = {
        "cut_s": CUT_S,
        "last_seq_before_cut": before[-1]["seq"],
        "first_seq_after_heal": after[0]["seq"],
        "resumed_s_after_heal": round(after[0]["t"] - healed_at, 2),
        "missing": len(missing),
        "gaps": gaps,
        "missing_range": [missing[0], missing[-1]] if missing else None,
        "session": "re-established" if session_lost else "kept",
        "learner_alive_events_s_from_cut": alive,
        "actor_link_events": [
            (round(e["t"] - cut_at, 1), e["matching"], e["learner_alive"]) for e in actor.of("link")
        ],
        "actor_put_blocked": actor.of("put_blocked")[:5],
    }
    print("\nnetns partition:", json.dumps(summary))
    assert learner.of("bye") and actor.of("bye"), (learner_err, actor_err)
    # One partition, at most one gap: the stream is whole before the cut and after the heal.
    assert gaps <= 1
    assert not missing or before[-1]["seq"] < missing[0] <= missing[-1] < after[0]["seq"]
