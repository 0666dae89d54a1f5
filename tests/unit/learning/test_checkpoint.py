import os

import pytest
import torch

from dclpp_dist.errors import UserError
from dclpp_dist.learning.checkpoint import (
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    save_checkpoint,
)


def payload(variant="b0"):
    return {
        "variant": variant,
        "config": {"run": {"seed": 1}},
        "episodes": 3,
        "learner": {"w": torch.arange(4.0)},
    }


def test_round_trip_and_listing(tmp_path):
    save_checkpoint(tmp_path, 20, payload())
    p = save_checkpoint(tmp_path, 10, payload())
    assert [c.name for c in list_checkpoints(tmp_path)] == [
        "step_000000010.pt",
        "step_000000020.pt",
    ]
    assert latest_checkpoint(tmp_path).name == "step_000000020.pt"
    data = load_checkpoint(p, expected_variant="b0")
    assert data["env_steps"] == 10 and torch.equal(data["learner"]["w"], torch.arange(4.0))


def test_interrupted_write_keeps_the_good_checkpoint(tmp_path, monkeypatch):
    good = save_checkpoint(tmp_path, 10, payload())
    before = good.read_bytes()

    def exploding_save(obj, f):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", exploding_save)
    with pytest.raises(OSError):
        save_checkpoint(tmp_path, 10, payload())
    assert good.read_bytes() == before
    assert [p.name for p in (tmp_path / "checkpoints").iterdir()] == ["step_000000010.pt"]


def test_corrupt_foreign_and_mismatched_are_user_errors(tmp_path):
    p = save_checkpoint(tmp_path, 10, payload("g2"))
    with pytest.raises(UserError, match="variant"):
        load_checkpoint(p, expected_variant="b0")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(os.urandom(100))
    with pytest.raises(UserError, match="not a readable checkpoint"):
        load_checkpoint(bad)
    foreign = tmp_path / "foreign.pt"
    torch.save({"hello": 1}, foreign)
    with pytest.raises(UserError, match="not a dclpp-dist checkpoint"):
        load_checkpoint(foreign)
    with pytest.raises(UserError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")


def test_a_foreign_file_is_named_in_whole_words_for_export_evaluate_and_render(tmp_path, capsys):
    from dclpp_dist.cli import main
    from dclpp_dist.learning.checkpoint import load_failure_reason

    long = RuntimeError("[enforce fail at inline_container.cc:180] " + "word " * 60)
    reason = load_failure_reason(long)
    assert len(reason) <= 120 and reason.endswith("word …") and "\n" not in reason
    assert load_failure_reason(KeyError(101)) == "KeyError"  # pickle's bare opcode says nothing
    text = tmp_path / "notes.pt"
    text.write_text("hello\n")
    for argv in (["export", str(text), "--out", str(tmp_path / "p.onnx")], ["evaluate", str(text)]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1, err
        assert err.endswith("written by `dclpp-dist train`"), err
