"""Which replay rows a resume may trust (replay_ring): hand cases and a simulated ring."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dclpp_dist.learning.replay_ring import (
    RingState,
    compaction_moves,
    next_fence,
    rebased_write_count,
    surviving_rows,
)


def test_nothing_written_since_keeps_every_row():
    assert surviving_rows(RingState(130, 100, 100), fence=130) == range(30, 130)
    assert surviving_rows(RingState(40, 40, 100), fence=40) == range(0, 40)


def test_rows_written_after_a_wrapped_checkpoint_drop_the_rows_they_replaced():
    # cursor 30 at the checkpoint; writes 130..149 replaced rows 30..49 (positions 30..49).
    assert surviving_rows(RingState(130, 100, 100), fence=150) == range(50, 130)


def test_writes_into_free_slots_drop_nothing_until_they_wrap():
    assert surviving_rows(RingState(40, 40, 100), fence=100) == range(0, 40)
    assert surviving_rows(RingState(40, 40, 100), fence=110) == range(10, 40)


def test_a_full_lap_since_the_checkpoint_leaves_nothing():
    assert len(surviving_rows(RingState(130, 100, 100), fence=230)) == 0
    assert len(surviving_rows(RingState(130, 100, 100), fence=999)) == 0


def test_compaction_moves_only_rows_outside_the_prefix_onto_free_positions():
    # capacity 10, survivors 7..12 at positions 7, 8, 9, 0, 1, 2.
    movers, holes = compaction_moves(range(7, 13), 10)
    assert movers.tolist() == [7, 8, 9] and holes.tolist() == [3, 4, 5]
    assert [m.tolist() for m in compaction_moves(range(0, 6), 10)] == [[], []]
    assert [m.tolist() for m in compaction_moves(range(30, 130), 100)] == [[], []]


def test_rebased_write_count_puts_the_next_write_after_the_prefix():
    assert rebased_write_count(6, 17, 10) == 26
    assert rebased_write_count(0, 230, 100) == 300
    assert rebased_write_count(5, 15, 10) == 15


def test_fence_rises_only_when_an_insert_would_pass_it():
    assert next_fence(100, 90, 10, slack_rows=5) is None
    assert next_fence(100, 95, 10, slack_rows=5) == 110


def test_ring_state_rejects_impossible_records():
    with pytest.raises(ValueError):
        RingState(5, 6, 10)
    with pytest.raises(ValueError):
        RingState.from_dict({"write_count": 5, "size": 5})
    assert RingState.from_dict(RingState(13, 10, 10).to_dict()) == RingState(13, 10, 10)


@settings(max_examples=200, deadline=None)
@given(
    capacity=st.integers(1, 12),
    before=st.lists(st.integers(1, 9), max_size=6),
    after=st.lists(st.integers(1, 9), max_size=6),
    slack=st.integers(0, 5),
)
def test_survivors_are_exactly_the_untouched_rows_and_compaction_keeps_them(
    capacity, before, after, slack
):
    """A ring of write counts: the rows that survive a checkpoint are ones it held, untouched."""
    ring = np.full(capacity, -1)
    written, fence = 0, 0

    def insert(n):
        nonlocal written, fence
        fence = next_fence(fence, written, n, slack) or fence
        for w in range(written, written + n):
            ring[w % capacity] = w
        written += n

    for n in before:
        insert(n)
    state = RingState(written, min(written, capacity), capacity)
    held = {int(w) for w in ring if w >= 0}
    for n in after:
        insert(n)
    assert fence >= written
    rows = surviving_rows(state, fence)
    assert set(rows) <= held
    assert all(ring[w % capacity] == w for w in rows)
    # Exactly: every held row not overwritten survives when the fence has no slack beyond.
    if fence == written:
        assert set(rows) == {w for w in held if ring[w % capacity] == w}
    movers, holes = compaction_moves(rows, capacity)
    ring[holes] = ring[movers]
    assert sorted(ring[: len(rows)].tolist()) == list(rows)
    now = RingState(rebased_write_count(len(rows), fence, capacity), len(rows), capacity)
    assert now.cursor == len(rows) % capacity and now.write_count >= fence
    assert len(surviving_rows(now, fence)) == len(rows)
