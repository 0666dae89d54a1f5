"""Sent ledger: loss after a stream's last received chunk, counted once the actor has left."""

import pytest

from dclpp_dist.transport.messages import SequenceTracker
from dclpp_dist.transport.sent_ledger import SentLedger

INC = 77


def receive(tracker, actor_id, seq, first, n, incarnation=INC):
    assert tracker.observe(actor_id, incarnation, seq, first, n).accepted


def expected_index(tracker):
    def index(actor_id, incarnation, sender=""):
        got = tracker.expected(actor_id, incarnation, sender)
        return None if got is None else got[1]

    return index


def test_the_tail_is_counted_only_after_departure_and_grace():
    tracker, ledger = SequenceTracker(), SentLedger(grace_s=10.0)
    receive(tracker, 3, 0, 0, 50)
    receive(tracker, 3, 1, 50, 50)
    ledger.on_status(3, INC, 200)  # two more chunks of 50 are in flight, or lost
    assert ledger.settle(expected_index(tracker), now=0.0) == 0  # still a member
    ledger.on_departure(3, now=100.0)
    assert ledger.settle(expected_index(tracker), now=105.0) == 0  # within the grace
    assert ledger.settle(expected_index(tracker), now=110.0) == 100
    assert ledger.lost == 100
    assert ledger.settle(expected_index(tracker), now=111.0) == 0  # judged once, not per pass


def test_a_late_chunk_takes_its_share_back_and_gaps_are_not_counted_twice():
    tracker, ledger = SequenceTracker(), SentLedger(grace_s=0.0)
    receive(tracker, 1, 0, 0, 50)
    ledger.on_status(1, INC, 200)
    ledger.on_departure(1, now=0.0)
    assert ledger.settle(expected_index(tracker), now=1.0) == 150
    # seq 1 is lost for good, seq 2 arrives late: the tracker counts the gap, the tail shrinks.
    verdict = tracker.observe(1, INC, 2, 100, 50)
    assert verdict.lost == 50
    assert ledger.settle(expected_index(tracker), now=2.0) == -100
    assert ledger.lost + tracker.lost_transitions == 100  # seq 1 and seq 3, once each


def test_the_final_status_after_departure_still_counts():
    tracker, ledger = SequenceTracker(), SentLedger(grace_s=5.0)
    receive(tracker, 2, 0, 0, 10)
    ledger.on_status(2, INC, 10)
    ledger.on_departure(2, now=0.0)
    ledger.on_status(2, INC, 30)  # the reliable last status arrives after the liveliness drop
    assert ledger.settle(expected_index(tracker), now=6.0) == 20


def test_a_stream_never_received_is_not_judged():
    tracker, ledger = SequenceTracker(), SentLedger(grace_s=0.0)
    ledger.on_status(5, INC, 500)  # e.g. it sent everything to a learner that died
    ledger.on_departure(5, now=0.0)
    assert ledger.settle(expected_index(tracker), now=1.0) == 0 and ledger.lost == 0


def test_a_flap_unjudges_the_live_stream_but_a_restart_keeps_the_dead_one_judged():
    tracker, ledger = SequenceTracker(), SentLedger(grace_s=0.0)
    receive(tracker, 4, 0, 0, 10)
    ledger.on_status(4, INC, 30)
    ledger.on_departure(4, now=0.0)
    assert ledger.settle(expected_index(tracker), now=1.0) == 20
    ledger.on_return(4)
    ledger.on_status(4, INC, 40)  # the same incarnation is alive: it was a flap
    assert ledger.lost == 0
    # Later it dies for real and a new incarnation takes its id.
    ledger.on_departure(4, now=10.0)
    ledger.on_return(4)
    ledger.on_status(4, INC + 1, 0)
    assert ledger.settle(expected_index(tracker), now=11.0) == 30
    assert ledger.lost == 30


def test_grace_must_not_be_negative():
    with pytest.raises(ValueError):
        SentLedger(grace_s=-1)
