"""ZenohAliveWatcher: a withdrawal that a liveliness get contradicts leaves the key alive (the
stale DELETE of an old link after a partition); one that it confirms removes the key. The get
never blocks `alive()`: it answers later, on Zenoh's callback thread."""

import threading
import time
from types import SimpleNamespace

import zenoh

from dclpp_dist.transport.zenoh_bus import RECHECK_TIMEOUT_S, ZenohAliveWatcher

KEY = "dclpp/run/alive/actor/3"


class FakeLiveliness:
    """A liveliness get that answers `answering` when `finish()` is called (a get without a
    callback handler blocks for its whole timeout first, as a real one may)."""

    def __init__(self, answering: set[str]):
        self.answering = answering
        self.gets = 0
        self.pending: list = []

    def _replies(self):
        return [SimpleNamespace(ok=SimpleNamespace(key_expr=k)) for k in sorted(self.answering)]

    def get(self, key_expr, handler=None, timeout=None):
        self.gets += 1
        if handler is None:
            time.sleep(timeout)
            return self._replies()
        self.pending.append(handler)
        return None

    def finish(self):
        """Answer every get in flight, then end it (Zenoh calls the handler's drop)."""
        pending, self.pending = self.pending, []
        for handler in pending:
            for reply in self._replies():
                handler.callback(reply)
            handler.drop()


def watcher(answering: set[str]):
    w = object.__new__(ZenohAliveWatcher)  # no session: only the event logic is under test
    w.key_expr = "dclpp/run/alive/**"
    w._lock = threading.Lock()
    w._changed = threading.Condition(w._lock)
    w._alive, w._seen, w._recheck = set(), set(), set()
    w._checking = None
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
    assert w.alive() == {KEY} and live.gets == 1  # kept while the get runs: no false departure
    generation = w.generation
    live.finish()
    assert w.generation != generation  # the caller knows to read again
    assert w.alive() == {KEY} and live.gets == 1
    assert w.alive() == {KEY} and live.gets == 1  # asked once per withdrawal, not per call


def test_a_real_withdrawal_removes_the_key():
    w, live = watcher(answering=set())
    w._on_sample(event(zenoh.SampleKind.PUT))
    assert w.alive() == {KEY} and live.gets == 0  # no withdrawal: no get
    w._on_sample(event(zenoh.SampleKind.DELETE))
    w.alive()
    live.finish()
    assert w.alive() == set() and live.gets == 1


def test_a_flapping_token_never_blocks_alive_and_costs_one_get_at_a_time():
    w, live = watcher(answering={KEY})
    started = time.monotonic()
    for _ in range(20):
        w._on_sample(event(zenoh.SampleKind.PUT))
        w._on_sample(event(zenoh.SampleKind.DELETE))
        assert w.alive() == {KEY}
    assert time.monotonic() - started < RECHECK_TIMEOUT_S  # 20 blocking gets took 10 s
    assert live.gets == 1  # one in flight; the later withdrawals wait for it to end
    live.finish()
    w.alive()  # the next withdrawal's recheck starts now
    assert live.gets == 2
    live.finish()
    assert w.alive() == {KEY}


def test_a_key_declared_again_while_its_recheck_runs_stays_alive():
    w, live = watcher(answering=set())  # the get saw no token (it went between)
    w._on_sample(event(zenoh.SampleKind.PUT))
    w._on_sample(event(zenoh.SampleKind.DELETE))
    w.alive()
    w._on_sample(event(zenoh.SampleKind.PUT))  # back before the get ended
    live.finish()
    assert w.alive() == {KEY}
