"""ZenohAliveWatcher: a withdrawal that a liveliness get contradicts leaves the key alive (the
stale DELETE of an old link after a partition); one that it confirms removes the key."""

import threading
from types import SimpleNamespace

import zenoh

from dclpp_dist.transport.zenoh_bus import ZenohAliveWatcher

KEY = "dclpp/run/alive/actor/3"


class FakeLiveliness:
    def __init__(self, answering: set[str]):
        self.answering = answering
        self.gets = 0

    def get(self, key_expr, timeout):
        self.gets += 1
        return [SimpleNamespace(ok=SimpleNamespace(key_expr=k)) for k in sorted(self.answering)]


def watcher(answering: set[str]):
    w = object.__new__(ZenohAliveWatcher)  # no session: only the event logic is under test
    w.key_expr = "dclpp/run/alive/**"
    w._lock = threading.Lock()
    w._changed = threading.Condition(w._lock)
    w._alive, w._seen, w._recheck = set(), set(), set()
    w._generation, w._closed = 0, False
    live = FakeLiveliness(answering)
    w._session = SimpleNamespace(liveliness=lambda: live)
    return w, live


def event(kind):
    return SimpleNamespace(key_expr=KEY, kind=kind)


def test_a_stale_withdrawal_is_overruled_by_the_token_that_answers():
    w, live = watcher(answering={KEY})
    w._on_sample(event(zenoh.SampleKind.PUT))  # the reconnected client's token
    w._on_sample(event(zenoh.SampleKind.DELETE))  # the old link's lease expires later
    assert w.alive() == {KEY} and live.gets == 1
    assert w.alive() == {KEY} and live.gets == 1  # asked once per withdrawal, not per call


def test_a_real_withdrawal_removes_the_key():
    w, live = watcher(answering=set())
    w._on_sample(event(zenoh.SampleKind.PUT))
    assert w.alive() == {KEY} and live.gets == 0  # no withdrawal: no get
    w._on_sample(event(zenoh.SampleKind.DELETE))
    assert w.alive() == set() and live.gets == 1
