"""Ingest credits, the actor's side: grants, absent entries, a new learner epoch, a reset."""

import pytest

from dclpp_dist.runtime.credit import FIRST_WINDOW_CHUNKS, IngestCredit

A, INC = 4, 77


def allowed(credit, seqs):
    return [s for s in seqs if credit.allows(s)]


def test_before_any_control_a_stream_may_send_its_first_window():
    credit = IngestCredit(window=3)
    assert allowed(credit, range(10)) == [0, 1, 2]


def test_a_grant_moves_the_limit_and_only_its_own_stream_counts():
    credit = IngestCredit(window=3)
    credit.on_control(5, [(A, INC, 7), (A, INC + 1, 50), (A + 1, INC, 50)], A, INC, seq=3)
    assert credit.limit == 7 and credit.allows(6) and not credit.allows(7)


def test_a_control_without_an_entry_keeps_the_limit_and_an_older_grant_never_lowers_it():
    credit = IngestCredit(window=3)
    credit.on_control(5, [(A, INC, 9)], A, INC, seq=4)
    credit.on_control(5, [], A, INC, seq=9)  # the learner has not decoded more yet
    assert credit.limit == 9
    credit.on_control(5, [(A, INC, 6)], A, INC, seq=9)  # a late, older grant
    assert credit.limit == 9 and not credit.allows(9)


def test_the_first_control_adopts_the_initial_window_without_widening_it():
    credit = IngestCredit(window=3)
    credit.on_control(5, [], A, INC, seq=3)  # three sent before the learner knew the stream
    assert credit.limit == 3 and not credit.allows(3)


def test_a_new_learner_epoch_that_does_not_know_the_stream_grants_a_fresh_window():
    credit = IngestCredit(window=3)
    credit.on_control(5, [(A, INC, 10)], A, INC, seq=10)
    assert not credit.allows(10)
    # A restarted learner: its tracker knows the stream only once a chunk arrives (or from an
    # older checkpoint, granting below what was sent): without a fresh window, a deadlock.
    credit.on_control(6, [], A, INC, seq=10)
    assert allowed(credit, range(20)) == list(range(13))
    credit.on_control(6, [(A, INC, 8)], A, INC, seq=10)  # the checkpoint's stale view
    assert credit.limit == 13
    credit.on_control(6, [(A, INC, 14)], A, INC, seq=13)
    assert credit.limit == 14


def test_reset_grants_a_window_beyond_the_next_seq():
    credit = IngestCredit(window=2)
    credit.on_control(5, [(A, INC, 4)], A, INC, seq=4)
    credit.reset(4)  # the learner came back after a partition: what was in flight may be lost
    assert credit.limit == 6


def test_a_learner_that_grants_nothing_holds_nothing_back_until_one_does():
    credit = IngestCredit(window=2)
    credit.on_control(5, None, A, INC, seq=2)
    assert credit.allows(1000)
    credit.on_control(5, [], A, INC, seq=40)
    assert credit.limit == 42 and not credit.allows(42)


def test_the_window_is_at_least_one():
    with pytest.raises(ValueError):
        IngestCredit(window=0)


def test_before_any_grant_a_stream_may_send_one_chunk():
    # A fleet starting at once puts one chunk per actor into the learner's queue, not a grant each.
    credit = IngestCredit()
    assert credit.window == FIRST_WINDOW_CHUNKS == 1
    assert credit.allows(0) and not credit.allows(1)
    credit.on_control(1, [(7, 9, 6)], actor_id=7, incarnation=9, seq=1)
    assert credit.allows(5) and not credit.allows(6)
