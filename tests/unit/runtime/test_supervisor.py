"""Supervisor and process shell without real processes: back-off, run finished, refusals,
signals; resume's run-directory checks."""

from __future__ import annotations

import signal
import time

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


def test_a_restart_names_its_predecessors_holder(pool, monkeypatch):
    p, clock = pool
    started = []

    class Recorded(FakeProcess):
        def __init__(self, *args, **kwargs):
            super().__init__()
            started.append(kwargs["kwargs"])

    monkeypatch.setattr(p._ctx, "Process", Recorded)
    FakeProcess.exitcodes = [1, 1]
    p.start()
    clock.now += 0.1
    p.check()
    clock.now = p.slots[0].restart_at
    p.check()
    first, second = started
    assert first["predecessor"] is None and first["holder"]
    assert second["predecessor"] == first["holder"] != second["holder"]


class Lives:
    """Alive for `polls` calls of is_alive, then exits with `exitcode`; terminate() ends it."""

    def __init__(self, exitcode: int, polls: int):
        self.code, self.polls, self.terminated, self.pid = exitcode, polls, False, 1
        self.exitcode = None

    def start(self):
        pass

    def is_alive(self):
        if self.terminated or self.polls <= 0:
            self.exitcode = -15 if self.terminated else self.code
            return False
        self.polls -= 1
        return True

    def terminate(self):
        self.terminated = True

    def join(self, timeout=None):
        pass


def test_a_refused_id_stops_only_its_own_actor(monkeypatch):
    refused, running = Lives(EXIT_ID_TAKEN, 0), Lives(0, 20)
    processes = iter([refused, running])

    class Ctx:
        @staticmethod
        def Process(*args, **kwargs):
            return next(processes)

    class NoSignals:
        def install(self):
            return self

        def __call__(self):
            return False

    monkeypatch.setattr(supervisor.mp, "get_context", lambda method: Ctx)
    monkeypatch.setattr(supervisor, "start_shielded", lambda process: process.start())
    monkeypatch.setattr(supervisor, "StopFlag", NoSignals)
    code = supervisor.run_actors(
        Config(), Endpoints(connect=("tcp/127.0.0.1:1",)), [5, 6], poll_s=0
    )
    assert not running.terminated, "the refusal of id 5 stopped actor 6"
    assert running.exitcode == 0 and code == EXIT_ID_TAKEN


def _record_first_signal(out: str) -> None:
    from pathlib import Path

    flag = StopFlag().install()
    Path(out).with_name("ready").write_text("")
    deadline = time.monotonic() + 20
    while not flag() and time.monotonic() < deadline:
        time.sleep(0.01)
    Path(out).write_text(flag.describe())


def test_stop_flag_records_the_signal():
    flag = StopFlag()
    assert not flag()
    flag._on_signal(signal.SIGTERM, None)
    assert flag() and flag.signal_name == "SIGTERM" and flag.describe() == "SIGTERM"


def test_ctrl_c_stays_named_ctrl_c_when_the_supervisors_sigterm_follows():
    flag = StopFlag()
    flag._on_signal(signal.SIGINT, None)  # the terminal's Ctrl-C, to the whole process group
    flag._on_signal(signal.SIGTERM, None)  # then the supervisor's stop
    assert flag.signal_name == "SIGINT" and flag.describe() == "SIGINT (Ctrl-C)"


def test_stop_process_sends_the_signal_it_is_given(tmp_path):
    import multiprocessing as mp

    from dclpp_dist.runtime.supervisor import stop_process

    ctx = mp.get_context("spawn")
    out = tmp_path / "got"
    p = ctx.Process(target=_record_first_signal, args=(str(out),))
    p.start()
    deadline = time.monotonic() + 30
    while not (tmp_path / "ready").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    stop_process(p, 10, signal.SIGINT)
    assert p.exitcode == 0 and out.read_text() == "SIGINT (Ctrl-C)"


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


def test_the_start_line_says_plainly_why_the_learner_took_its_threads(monkeypatch):
    from dclpp_dist.runtime import wiring

    cfg = Config()
    monkeypatch.setattr(wiring, "cpu_count", lambda: 2)
    assert wiring.learner_threads(cfg, 2) == 1
    assert wiring.describe_learner_threads(2) == (
        "2 CPUs, one left to each of the 2 local actor(s): at least 1"
    )
    monkeypatch.setattr(wiring, "cpu_count", lambda: 16)
    assert wiring.learner_threads(cfg, 4) == 12
    assert wiring.describe_learner_threads(4) == "16 CPUs, one left to each of the 4 local actor(s)"
    assert wiring.describe_learner_threads(0) == "one per CPU (16)"
