"""Reading a run's session log: the non-finite stop and the env steps it records."""

from dclpp_dist.runtime import wiring
from dclpp_dist.runtime.run_log import logged_env_steps, non_finite_stop, read_run_log


def test_events_round_trip_and_a_torn_line_is_skipped(tmp_path):
    wiring.append_run_log(tmp_path, "start", env_steps=0, updates=0)
    with open(tmp_path / "run_log.jsonl", "a") as f:
        f.write('{"event": "stop", "env_st')  # a session killed mid-write
        f.write("\n[1, 2]\n")
    wiring.append_run_log(tmp_path, "failed", env_steps=5029, updates=5000, reason="why")
    log = read_run_log(tmp_path)
    assert [e["event"] for e in log] == ["start", "failed"]
    assert non_finite_stop(log) == (5029, "why") and logged_env_steps(log) == 5029
    assert read_run_log(tmp_path / "missing") == []


def test_a_failed_session_followed_by_a_resumed_one_is_no_stop():
    log = [
        {"event": "start", "env_steps": 0},
        {"event": "failed", "env_steps": 900, "reason": "x"},
        {"event": "start", "env_steps": 800},
        {"event": "stop", "env_steps": 3000},
    ]
    assert non_finite_stop(log) is None and logged_env_steps(log) == 3000
    assert non_finite_stop(log[:2]) == (900, "x")
    assert non_finite_stop([]) is None and logged_env_steps([{"event": "start"}]) is None
