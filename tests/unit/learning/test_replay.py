"""Replay buffer on disk, its save/restore, and the update-to-data rate limiter."""

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dclpp_dist.benchmarks.learner import synthetic_transitions
from dclpp_dist.config import ReplayConfig
from dclpp_dist.learning.replay import UTDRateLimiter, make_replay
from dclpp_dist.learning.replay_ring import RingState
from dclpp_dist.learning.replay_store import ReplayDamaged, persist_replay, restore_replay

CFG = ReplayConfig(capacity=200)


def test_sample_has_torchrl_keys_and_batch_shape(tmp_path):
    rb = make_replay(CFG, tmp_path, batch_size=32, device="cpu")
    rb.extend(synthetic_transitions(50, "g2"))
    batch = rb.sample()
    assert batch.batch_size == (32,)
    assert batch["points"].shape == (32, 90, 6) and batch["next", "points"].shape == (32, 90, 6)
    assert batch["next", "terminated"].dtype == torch.bool
    assert batch["policy_version"].dtype == torch.int64
    assert any((tmp_path / "storage").rglob("*.memmap"))


def test_persist_and_restore_give_back_contents_and_write_cursor(tmp_path):
    scratch = tmp_path / "replay"
    rb = make_replay(CFG, scratch, batch_size=16)
    data = synthetic_transitions(250, "b0", seed=1)  # wraps the 200-slot ring once
    rb.extend(data[:150])
    rb.extend(data[150:])
    state = persist_replay(rb, scratch)
    assert state == RingState(write_count=250, size=200, capacity=200)
    original = rb[:].clone()

    restored = make_replay(CFG, scratch, batch_size=16)
    assert restore_replay(restored, scratch, state) == (state, False)
    assert len(restored) == 200 and (restored[:] == original).all()
    # The next write goes to slot 50, where the first save left it.
    more = synthetic_transitions(10, "b0", seed=2)
    restored.extend(more)
    assert (restored[50:60] == more).all() and (restored[60:] == original[60:]).all()
    assert restored.sample()["points"].shape == (16, 90, 3)


def test_restore_without_files_is_damage_not_a_crash(tmp_path):
    rb = make_replay(CFG, tmp_path / "a", batch_size=4)
    with pytest.raises(ReplayDamaged):
        restore_replay(rb, tmp_path / "nothing", RingState(10, 10, 200))


def test_rate_limiter_hand_cases():
    lim = UTDRateLimiter(target_ratio=1.0, error_buffer_updates=50, min_inserts=100)
    assert not lim.learner_may_update(0, 99)
    assert not lim.collection_should_pause(0, 99)
    assert lim.learner_may_update(0, 100)
    assert not lim.collection_should_pause(50, 100)  # 50 behind: inside the buffer
    assert lim.collection_should_pause(49, 100)  # 51 behind
    assert lim.learner_may_update(149, 100) and not lim.learner_may_update(150, 100)
    assert lim.lag(149, 100) == -49


def test_rate_limiter_band_does_not_grow_with_the_run():
    """The old relative band allowed 40k frozen updates at 200k inserts; the buffer stays fixed."""
    lim = UTDRateLimiter(target_ratio=1.0, error_buffer_updates=100, min_inserts=100)
    inserts = 200_000
    assert lim.collection_should_pause(inserts - 101, inserts)
    assert not lim.learner_may_update(inserts + 100, inserts)
    half = UTDRateLimiter(target_ratio=0.5, error_buffer_updates=100, min_inserts=100)
    assert half.collection_should_pause(100_000 - 101, inserts)
    assert not half.learner_may_update(100_100, inserts)


def test_rate_limiter_rejects_a_buffer_below_one_update():
    with pytest.raises(ValueError):
        UTDRateLimiter(target_ratio=1.0, error_buffer_updates=0.5, min_inserts=0)


limiters = st.builds(
    UTDRateLimiter,
    target_ratio=st.floats(0.01, 16.0),
    error_buffer_updates=st.floats(1.0, 500.0),
    min_inserts=st.integers(0, 500),
)


@settings(max_examples=400, deadline=None)
@given(limiters, st.integers(0, 10**7), st.integers(0, 10**7))
def test_rate_limiter_never_deadlocks(lim, updates, inserts):
    assert lim.learner_may_update(updates, inserts) or not lim.collection_should_pause(
        updates, inserts
    )


@settings(max_examples=200, deadline=None)
@given(limiters, st.integers(0, 10**6), st.integers(0, 10**6), st.integers(1, 1000))
def test_rate_limiter_is_monotone(lim, updates, inserts, k):
    if lim.learner_may_update(updates, inserts):
        assert lim.learner_may_update(max(updates - k, 0), inserts)
        assert lim.learner_may_update(updates, inserts + k)
    if lim.collection_should_pause(updates, inserts):
        assert lim.collection_should_pause(max(updates - k, 0), inserts)
    if inserts < lim.min_inserts:
        assert not lim.learner_may_update(updates, inserts)


@settings(max_examples=60, deadline=None)
@given(limiters, st.lists(st.booleans(), min_size=50, max_size=400), st.integers(1, 50))
def test_rate_limiter_keeps_an_interleaving_inside_the_buffer(lim, choices, chunk):
    """Chunks are inserted unless held, the learner updates when allowed; both make progress,
    and the learner never runs ahead of the target by more than the buffer nor lags it by more
    than the buffer plus one chunk."""
    updates = inserts = 0
    for prefer_learner in choices:
        may_update = lim.learner_may_update(updates, inserts)
        may_insert = not lim.collection_should_pause(updates, inserts)
        assert may_update or may_insert
        if may_update and (prefer_learner or not may_insert):
            updates += 1
        else:
            inserts += chunk  # a chunk is inserted whole, never dropped
        if inserts >= lim.min_inserts and inserts > 0:
            assert updates <= lim.target_ratio * inserts + lim.error_buffer_updates
            if inserts > lim.min_inserts + chunk:
                assert lim.lag(updates, inserts) <= (
                    lim.error_buffer_updates + lim.target_ratio * chunk + 1e-9
                )
