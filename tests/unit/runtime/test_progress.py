"""The progress line (elapsed, rates, ETAs) and the status figures in the scalar logger."""

import math

from dclpp_dist.runtime.progress import (
    RUN_SCALARS,
    Start,
    duration,
    eta_s,
    log_run_scalars,
    progress_line,
)

FIELDS = dict(
    env_steps=50_000,
    updates=49_900,
    episodes=321,
    success_rate_recent=0.25,
    utd_ratio=0.998,
    policy_lag_mean=3.5,
    actors_alive=2,
    transitions_lost=4,
    messages_rejected=1,
    transitions_per_s=100.0,
    updates_per_s=99.0,
    utd_lag_updates=100.0,
    replay_size=50_000,
    warm_start_done=True,
)


def test_durations():
    assert duration(42.4) == "42s"
    assert duration(425) == "7m05s"
    assert duration(3 * 3600 + 125) == "3h02m"
    assert duration(math.inf) == "?"


def test_eta_uses_this_incarnations_rate():
    # 10,000 steps since a resume at 40,000, in 100 s: 100/s, 150,000 to go.
    assert eta_s(50_000, 200_000, 40_000, 100.0) == 1500.0
    assert eta_s(200_000, 200_000, 0, 5.0) == 0.0
    assert eta_s(40_000, 200_000, 40_000, 100.0) == math.inf


def test_progress_line_has_elapsed_rates_and_etas():
    line = progress_line(FIELDS, 200_000, 1.0, 100.0, Start(40_000, 40_000), "policy")
    assert line.startswith("[  1m40s] env_steps 50000/200000 (25.0%, 100.0/s)  ")
    # One ETA, the later one: 150,000 steps at 100/s = 25m00s, 150,100 updates at 99/s = 25m16s.
    assert "updates 49900/200000 (99.0/s)  ETA 25m16s (set by updates)" in line
    assert line.count("ETA") == 1
    faster_learner = progress_line(
        {**FIELDS, "updates": 60_000}, 200_000, 1.0, 100.0, Start(40_000, 40_000), "policy"
    )
    assert "ETA 25m00s (set by env steps)" in faster_learner
    for part in ("success 25%", "utd 1.00", "lag 3.5", "actors 2", "lost 4", "rejected 1"):
        assert part in line


class Recorder:
    def __init__(self):
        self.logged = []

    def log_scalar(self, name, value, step):
        self.logged.append((name, value, step))


def test_every_run_figure_is_logged_against_env_steps():
    r = Recorder()
    log_run_scalars(r, FIELDS)
    assert {n for n, _, _ in r.logged} == {f"run/{n}" for n in RUN_SCALARS}
    assert all(step == 50_000 for _, _, step in r.logged)
    assert ("run/success_rate_recent", 0.25, 50_000) in r.logged
