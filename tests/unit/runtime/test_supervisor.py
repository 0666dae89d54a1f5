"""Supervisor and process shell without real processes: back-off, run finished, refusals,
signals; resume's run-directory checks."""

from __future__ import annotations

import signal

import pytest

from dclpp_dist.config import Config
from dclpp_dist.errors import UserError
from dclpp_dist.runtime import supervisor
from dclpp_dist.runtime.identity import EXIT_ID_TAKEN
from dclpp_dist.runtime.processes import Endpoints, StopFlag
from dclpp_dist.runtime.resume import check_fresh_run_dir, resume_config
from dclpp_dist.runtime.supervisor import (
    RESTART_BACKOFF_S,
    STABLE_AFTER_S,
    ActorPool,
    local_connect_endpoint,
)


class FakeProcess:
    """Dies with `exitcode` as soon as it is started."""

    exitcodes: list[int] = []

    def __init__(self, *args, **kwargs):
        self.exitcode = FakeProcess.exitcodes.pop(0) if FakeProcess.exitcodes else 1
        self.pid = 1

    def start(self):
        pass

    def is_alive(self):
        return False


class Clock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


@pytest.fixture
def pool(monkeypatch):
    clock = Clock()
    monkeypatch.setattr(supervisor.time, "monotonic", clock)
    p = ActorPool(Config(), Endpoints(connect=("tcp/127.0.0.1:1",)), [7])
    monkeypatch.setattr(p._ctx, "Process", FakeProcess)
    monkeypatch.setattr(supervisor, "start_shielded", lambda process: process.start())
    return p, clock


def test_back_off_grows_for_quick_deaths_and_resets_after_a_stable_run(pool):
    p, clock = pool
    FakeProcess.exitcodes = [1] * 20
    p.start()
    slot = p.slots[0]
    delays = []
    for _ in range(len(RESTART_BACKOFF_S) + 1):
        clock.now += 0.1  # died at once
        p.check()
        delays.append(round(slot.restart_at - clock.now, 3))
        clock.now = slot.restart_at
        p.check()  # restarted
    assert delays == [*RESTART_BACKOFF_S, RESTART_BACKOFF_S[-1]]
    clock.now += STABLE_AFTER_S + 1  # ran long enough before dying
    p.check()
    assert slot.restart_at - clock.now == RESTART_BACKOFF_S[0]
    assert p.restarts == len(RESTART_BACKOFF_S) + 1


def test_exit_0_means_the_run_finished_and_is_not_restarted(pool):
    p, clock = pool
    FakeProcess.exitcodes = [0]
    p.start()
    clock.now += 1
    p.check()
    assert p.all_done() and p.restarts == 0 and not p.any_refused()


def test_a_refused_id_is_not_restarted(pool):
    p, clock = pool
    FakeProcess.exitcodes = [EXIT_ID_TAKEN]
    p.start()
    clock.now += 1
    p.check()
    assert p.any_refused() and p.restarts == 0


def test_stop_flag_records_the_signal():
    flag = StopFlag()
    assert not flag()
    flag._on_signal(signal.SIGTERM, None)
    assert flag() and flag.signal_name == "SIGTERM"


def test_local_connect_endpoint():
    assert local_connect_endpoint("tcp/0.0.0.0:7447") == "tcp/127.0.0.1:7447"
    assert local_connect_endpoint("tcp/10.0.0.5:7447") == "tcp/10.0.0.5:7447"


def test_run_directory_checks(tmp_path):
    check_fresh_run_dir(tmp_path)  # empty: fine
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "step_000000100.pt").write_bytes(b"x")
    with pytest.raises(UserError, match="--resume"):
        check_fresh_run_dir(tmp_path)
    with pytest.raises(UserError, match="no such run directory"):
        resume_config(tmp_path / "missing")
    with pytest.raises(UserError, match="no checkpoint"):
        resume_config(tmp_path / "checkpoints")
