"""StaticBatch: one flat buffer whose views are a batch; copies keep the views, reject bad layouts."""

import pytest
import torch

from dclpp_dist.benchmarks.learner import synthetic_transitions
from dclpp_dist.learning.static_batch import ALIGN_BYTES, StaticBatch


def _leaves(td):
    return {k: td.get(k) for k in td.keys(include_nested=True, leaves_only=True)}


def test_every_leaf_is_an_aligned_view_of_the_one_buffer():
    static = StaticBatch(synthetic_transitions(7, "g2", seed=0), "cpu")
    start = static.buffer.data_ptr()
    leaves = _leaves(static.batch)
    assert len(leaves) == 10
    for key, t in leaves.items():
        offset = t.data_ptr() - start
        assert 0 <= offset and offset + t.numel() * t.element_size() <= static.nbytes, key
        assert offset % ALIGN_BYTES == 0, key
    # Views do not overlap: writing one leaf leaves every other one untouched.
    leaves[("next", "reward")].fill_(3.0)
    assert not any(t.float().eq(3.0).any() for k, t in leaves.items() if k != ("next", "reward"))


@pytest.mark.parametrize("variant", ["b0", "g2"])
def test_copy_writes_the_new_batch_into_the_same_tensors(variant):
    static = StaticBatch(synthetic_transitions(5, variant, seed=0), "cpu")
    before = {k: t.data_ptr() for k, t in _leaves(static.batch).items()}
    for seed in (1, 2):
        new = synthetic_transitions(5, variant, seed=seed)
        out = static.copy_(new)
        assert out is static.batch
        for key, t in _leaves(static.batch).items():
            assert t.data_ptr() == before[key], key
            assert torch.equal(t, new.get(key)), key


def test_a_batch_from_another_device_is_packed_and_copied_once(monkeypatch):
    # The path a CPU sample takes to a CUDA static batch, driven on a CPU: the leaves are packed
    # into one staging buffer, and the static buffer receives exactly one copy of all of it.
    static = StaticBatch(synthetic_transitions(4, "b0", seed=0), "cpu")
    new = synthetic_transitions(4, "b0", seed=3)
    copies = []
    real_copy = torch.Tensor.copy_
    lo, hi = static.buffer.data_ptr(), static.buffer.data_ptr() + static.nbytes

    def counting_copy(dst, src, non_blocking=False):
        if dst.data_ptr() < hi and lo < dst.data_ptr() + dst.nbytes:  # writes into the buffer
            copies.append(src.nbytes)
        return real_copy(dst, src, non_blocking)

    monkeypatch.setattr(torch.Tensor, "copy_", counting_copy)
    static._copy_staged(static._sources(new))
    monkeypatch.undo()
    assert copies == [static.nbytes]
    for key, t in _leaves(static.batch).items():
        assert torch.equal(t, new.get(key)), key


@pytest.mark.parametrize("change", ["shape", "dtype"])
def test_copy_rejects_a_batch_of_another_layout(change):
    static = StaticBatch(synthetic_transitions(5, "b0", seed=0), "cpu")
    bad = synthetic_transitions(5, "b0", seed=1)
    if change == "shape":
        bad.set(("next", "reward"), bad.get(("next", "reward")).reshape(5, 1, 1), inplace=False)
    else:
        bad.set("action", bad.get("action").double())
    with pytest.raises(ValueError, match="static batch holds"):
        static.copy_(bad)
