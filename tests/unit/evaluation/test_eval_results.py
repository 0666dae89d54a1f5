import csv
import json

import numpy as np
import pytest

from dclpp_dist.errors import UserError
from dclpp_dist.evaluation.eval_results import (
    CSV_COLUMNS,
    eval_csv_path,
    eval_json_path,
    list_eval_results,
    read_eval_results,
    write_eval_results,
)


def episodes(n_success, n=100):
    out = []
    for i in range(n):
        limit = 1.0 if i < 33 else 2.0 if i < 66 else 3.0
        out.append(
            {
                "task_seed": 4_000_001 + i,
                "speed_limit_mps": limit,
                "steps": 120,
                "time_s": 12.0,
                "path_length_m": 9.5,
                "arrived": i < n_success,
                "collided": i >= n_success,
                "left_world": False,
                "truncated": False,
            }
        )
    return out


def test_paths_beside_checkpoint(tmp_path):
    ckpt = tmp_path / "checkpoints" / "step_000010000.pt"
    assert eval_json_path(ckpt).name == "step_000010000.eval.json"
    assert eval_csv_path(ckpt).name == "step_000010000.eval.csv"


def test_round_trip_json_and_csv(tmp_path):
    ckpt = tmp_path / "checkpoints" / "step_000010000.pt"
    ckpt.parent.mkdir()
    meta = {"env_steps": 10_000, "variant": "b0", "run_seed": 3, "device": "cpu"}
    json_path, csv_path = write_eval_results(ckpt, meta, episodes(64))
    doc = read_eval_results(json_path)
    assert doc["checkpoint"] == "step_000010000.pt" and doc["env_steps"] == 10_000
    assert doc["variant"] == "b0" and doc["run_seed"] == 3 and doc["device"] == "cpu"
    assert doc["n_tasks"] == 100 and len(doc["episodes"]) == 100
    assert doc["metrics"]["rates"]["success"] == 0.64
    rows = list(csv.DictReader(csv_path.open()))
    assert tuple(rows[0]) == CSV_COLUMNS and len(rows) == 100
    assert rows[0]["outcome"] == "success" and rows[99]["outcome"] == "collision"
    assert rows[0]["variant"] == "b0" and rows[0]["env_steps"] == "10000"
    assert list_eval_results(tmp_path) == [json_path]
    assert not list(ckpt.parent.glob(".tmp-*"))


def test_numpy_values_are_written_as_plain_json(tmp_path):
    eps = episodes(1, n=2)
    eps[0].update(
        task_seed=np.int64(4_000_001),
        time_s=np.float32(1.5),
        arrived=np.bool_(True),
        extra=np.float64(0.25),
    )
    json_path, _ = write_eval_results(
        tmp_path / "step_000000001.pt", {"env_steps": 1, "variant": "e3", "run_seed": 1}, eps
    )
    doc = json.loads(json_path.read_text())
    assert doc["episodes"][0]["arrived"] is True and doc["episodes"][0]["extra"] == 0.25


def test_meta_must_name_steps_variant_seed(tmp_path):
    with pytest.raises(ValueError, match="run_seed"):
        write_eval_results(
            tmp_path / "step_000000001.pt", {"env_steps": 1, "variant": "e3"}, episodes(1, n=2)
        )


@pytest.mark.parametrize(
    "text, message",
    [
        ("{not json", "not a readable"),
        ("[1, 2]", "not a JSON object"),
        ('{"schema": 1}', "missing"),
    ],
)
def test_corrupt_files_are_user_errors(tmp_path, text, message):
    p = tmp_path / "step_000000001.eval.json"
    p.write_text(text)
    with pytest.raises(UserError, match=message):
        read_eval_results(p)


def test_wrong_schema_and_inconsistent_counts_are_user_errors(tmp_path):
    json_path, _ = write_eval_results(
        tmp_path / "step_000000001.pt",
        {"env_steps": 1, "variant": "e3", "run_seed": 1},
        episodes(1, n=2),
    )
    doc = json.loads(json_path.read_text())
    json_path.write_text(json.dumps({**doc, "schema": 99}))
    with pytest.raises(UserError, match="schema 99"):
        read_eval_results(json_path)
    json_path.write_text(json.dumps({**doc, "n_tasks": 5}))
    with pytest.raises(UserError, match="n_tasks"):
        read_eval_results(json_path)
    with pytest.raises(UserError, match="not found"):
        read_eval_results(tmp_path / "nope.eval.json")
