"""Actor identity: drawn ids avoid live ones; two claims of one id leave one holder; a restart
waits out its predecessor's token; task streams of processes never coincide."""

import random
import threading

import pytest

from dclpp_dist.runtime.identity import (
    AUTO_ID_HIGH,
    AUTO_ID_LOW,
    PREDECESSOR_WAIT_S,
    Claim,
    IdTaken,
    claim_actor_id,
    draw_actor_id,
    keeps_id,
    new_task_stream,
)
from dclpp_dist.sim.env import training_task_seed
from dclpp_dist.transport.keys import Keys
from dclpp_dist.transport.local_bus import LocalBus

KEYS = Keys("ident")


class Scripted:
    """Returns the scripted values in turn."""

    def __init__(self, values):
        self.values = list(values)

    def randrange(self, start, stop):
        value = self.values.pop(0)
        assert start <= value < stop
        return value


def test_a_drawn_id_is_never_a_live_one():
    taken = {AUTO_ID_LOW + 1, AUTO_ID_LOW + 2}
    assert (
        draw_actor_id(taken, Scripted([AUTO_ID_LOW + 1, AUTO_ID_LOW + 2, AUTO_ID_LOW + 7]))
        == AUTO_ID_LOW + 7
    )


def test_drawn_ids_lie_above_explicit_ranges_and_are_json_exact():
    rng = random.Random(0)
    ids = {draw_actor_id(set(), rng) for _ in range(1000)}
    assert len(ids) == 1000
    assert all(AUTO_ID_LOW <= i < AUTO_ID_HIGH for i in ids)
    assert all(float(i) == i for i in ids)


def test_a_restarted_actor_with_the_same_id_plays_other_tasks():
    first = {training_task_seed(1, 5, e, 11) for e in range(200)}
    restarted = {training_task_seed(1, 5, e, 12) for e in range(200)}
    serial = {training_task_seed(1, 5, e) for e in range(200)}
    assert not first & restarted and not first & serial and not restarted & serial
    assert training_task_seed(1, 5, 3, 0) == training_task_seed(1, 5, 3)  # serial unchanged


def test_task_streams_are_positive_and_distinct():
    streams = {new_task_stream() for _ in range(1000)}
    assert len(streams) == 1000 and min(streams) > 0


# ---- claims: declare first, then look for a second holder -----------------------------------


def test_keeps_id_rule():
    assert keeps_id("b", set(), {"b"})
    assert not keeps_id("b", {"a"}, {"b"}), "a holder seen before declaring wins"
    assert not keeps_id("a", {"b"}, {"a", "b"}), "even with a larger holder"
    assert keeps_id("a", set(), {"a", "b"}), "of two declared together, the smaller wins"
    assert not keeps_id("b", set(), {"a", "b"})
    assert not keeps_id("b", set(), {"", "b"}), "a bare (older) token counts as a holder"


class AtOneInstant:
    """A bus session whose claim declares only once every claimant has looked: the race of two
    processes started at the same instant, made certain."""

    def __init__(self, bus, barrier):
        self.bus, self.barrier = bus, barrier

    def watch_alive(self, key_expr):
        return self.bus.watch_alive(key_expr)

    def declare_alive(self, key):
        self.barrier.wait(timeout=10)
        return self.bus.declare_alive(key)


def _race(wanted, holders):
    network = LocalBus()
    barrier = threading.Barrier(len(holders))
    results: dict[str, object] = {}

    def claim(holder):
        bus = AtOneInstant(network.connect(), barrier)
        try:
            results[holder] = claim_actor_id(bus, KEYS, wanted, holder, settle_s=0.2)
        except IdTaken as exc:
            results[holder] = exc

    threads = [threading.Thread(target=claim, args=(h,)) for h in holders]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    return network, results


def test_two_claims_of_one_explicit_id_at_one_instant_leave_one_holder():
    network, results = _race(5, ["bb", "aa"])
    assert isinstance(results["aa"], Claim) and results["aa"].actor_id == 5
    assert isinstance(results["bb"], IdTaken)
    assert network.watch_alive(KEYS.alive_all()).alive() == {KEYS.alive("actor", 5, "aa")}


def test_the_loser_of_a_drawn_id_draws_again():
    same, other = AUTO_ID_LOW + 3, AUTO_ID_LOW + 4
    network = LocalBus()
    barrier = threading.Barrier(2)
    results = {}

    class FirstRaced(AtOneInstant):
        """Both draw `same` and declare it at one instant; the loser's next draw is alone."""

        def declare_alive(self, key):
            if f"/{same}/" in key:
                self.barrier.wait(timeout=10)
            return self.bus.declare_alive(key)

    def claim(holder):
        bus = FirstRaced(network.connect(), barrier)
        rng = Scripted([same, other])
        results[holder] = claim_actor_id(bus, KEYS, None, holder, rng=rng, settle_s=0.2)

    threads = [threading.Thread(target=claim, args=(h,)) for h in ("aa", "bb")]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert results["aa"].actor_id == same
    assert results["bb"].actor_id == other, "drew again, and avoided the id it lost"
    assert {k.rsplit("/", 2)[1] for k in network.watch_alive(KEYS.alive_all()).alive()} == {
        str(same),
        str(other),
    }


class FakeTime:
    def __init__(self, on_sleep=None):
        self.now, self.sleeps, self.on_sleep = 0.0, 0, on_sleep

    def clock(self):
        return self.now

    def sleep(self, s):
        self.now += s
        self.sleeps += 1
        if self.on_sleep:
            self.on_sleep(self)


def test_a_restart_waits_out_its_predecessors_token():
    network = LocalBus()
    predecessor = network.connect().declare_alive(KEYS.alive("actor", 5, "old"))
    t = FakeTime(lambda t: predecessor.close() if t.now >= 9.0 else None)
    claim = claim_actor_id(
        network.connect(), KEYS, 5, "new", predecessor="old", sleep=t.sleep, clock=t.clock
    )
    assert claim is not None and claim.actor_id == 5 and t.now >= 9.0


def test_a_restart_refuses_once_its_predecessors_lease_is_out():
    network = LocalBus()
    network.connect().declare_alive(KEYS.alive("actor", 5, "old"))
    t = FakeTime()
    with pytest.raises(IdTaken):
        claim_actor_id(
            network.connect(), KEYS, 5, "new", predecessor="old", sleep=t.sleep, clock=t.clock
        )
    assert PREDECESSOR_WAIT_S <= t.now < PREDECESSOR_WAIT_S + 1


@pytest.mark.parametrize("predecessor", [None, "old"])
def test_another_holder_of_the_id_is_refused_at_once(predecessor):
    network = LocalBus()
    network.connect().declare_alive(KEYS.alive("actor", 5, "other"))
    t = FakeTime()
    with pytest.raises(IdTaken):
        claim_actor_id(
            network.connect(), KEYS, 5, "new", predecessor=predecessor, sleep=t.sleep, clock=t.clock
        )
    assert t.sleeps == 0
    assert network.watch_alive(KEYS.alive_all()).alive() == {KEYS.alive("actor", 5, "other")}


def test_a_stop_while_waiting_for_the_predecessor_ends_the_claim():
    network = LocalBus()
    network.connect().declare_alive(KEYS.alive("actor", 5, "old"))
    t = FakeTime()
    claim = claim_actor_id(
        network.connect(),
        KEYS,
        5,
        "new",
        predecessor="old",
        stop=lambda: t.now > 1.0,
        sleep=t.sleep,
        clock=t.clock,
    )
    assert claim is None
