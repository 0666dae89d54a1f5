"""`bench drive`'s one-line summary under its JSON: what a person needs from the object."""

from dclpp_dist.benchmarks.drive import summary_line

RESULT = {
    "variant": "b0",
    "checkpoint_step": 200000,
    "scans": 1000,
    "answered": 998,
    "late": 3,
    "rate_hz": 10.0,
    "stops": {"no_goal": 1, "stale_odometry": 1},
    "latency_ms": {"p50": 4.21, "p99": 11.06, "max": 30.0, "mean": 5.0},
    "lockstep": {
        "tasks": 20,
        "equal_to_evaluate": 2,
        "same_outcome_as_evaluate": 18,
        "max_path_length_diff_m": 1.2345,
        "steps": 2000,
    },
}


def test_summary_line_says_latency_losses_and_lockstep_agreement():
    line = summary_line(RESULT)
    assert "\n" not in line
    assert line.startswith("bench drive (b0, step 200000): 998/1000 scans answered at 10 Hz")
    assert "latency p50 4.2 ms, p99 11.1 ms" in line
    assert "3 late, 2 safety stops" in line
    assert "lock-step: 18/20 tasks with evaluate's outcome, 2/20 also on its path" in line
    assert "(largest path-length difference 1.2345 m)" in line


def test_summary_line_without_lockstep_or_answers():
    line = summary_line({**RESULT, "lockstep": None, "answered": 0, "latency_ms": None})
    assert "lock-step" not in line and "latency" not in line and "0/1000 scans" in line
