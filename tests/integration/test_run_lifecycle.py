"""End of a run and Ctrl-C, with real processes: remote actors exit 0 when the learner reaches
its target, `status` sees the run finished, and a terminal's Ctrl-C stops `train` cleanly."""

from __future__ import annotations

import os
import signal
import time

import pytest

from tests.runtime_helpers import (
    SMALL_MODEL,
    TINY,
    StatusWatcher,
    kill_group,
    learner_args,
    spawn_cli,
)

pytestmark = pytest.mark.slow


def test_remote_actors_exit_0_when_the_run_finishes(tmp_path, free_port):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--run-id", "ends", *TINY, *SMALL_MODEL]
    learner = spawn_cli(
        learner_args(endpoint, tmp_path / "run", *common, env_steps=300),
        tmp_path / "learner.log",
    )
    actors = spawn_cli(
        ["actor", "--connect", endpoint, "--actors", "2", *common], tmp_path / "actors.log"
    )
    w = StatusWatcher(endpoint, "ends")
    try:
        assert w.wait_for(lambda w: w.learner is not None and w.learner.get("run_finished"), 240), (
            tmp_path / "learner.log"
        ).read_text()[-3000:]
        assert learner.wait(timeout=60) == 0
        finished_at = time.monotonic()
        # The remote actor command (2 processes) sees the run finished and exits by itself.
        assert actors.wait(timeout=30) == 0, (tmp_path / "actors.log").read_text()[-3000:]
        assert time.monotonic() - finished_at <= 30
    finally:
        w.close()
        kill_group(learner)
        kill_group(actors)
    text = (tmp_path / "actors.log").read_text()
    assert "Traceback" not in text and " ERROR " not in text, text[-3000:]
    assert text.count("the run finished; exiting") == 2, text[-3000:]


@pytest.mark.parametrize("after", ["startup", "training"])
def test_ctrl_c_of_train_logs_no_error(tmp_path, free_port, after):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = spawn_cli(
        [
            "train",
            "--actors",
            "2",
            "--env-steps",
            "1000000",
            "--run-dir",
            str(tmp_path / "run"),
            "--run-id",
            "ctrlc",
            "--listen",
            endpoint,
            *TINY,
            *SMALL_MODEL,
        ],
        tmp_path / "train.log",
    )
    w = StatusWatcher(endpoint, "ctrlc")
    try:
        if after == "training":
            assert w.wait_for(
                lambda w: (
                    w.learner is not None and w.learner["updates"] > 5 and len(w.actors()) == 2
                ),
                180,
            ), (tmp_path / "train.log").read_text()[-3000:]
        else:
            # The learner and actor processes have just been started: they are importing torch.
            log = tmp_path / "train.log"
            deadline = time.monotonic() + 120
            while "started learner (pid" not in log.read_text() and time.monotonic() < deadline:
                time.sleep(0.05)
        # A terminal's Ctrl-C: SIGINT to the whole process group at once.
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=180) == 0
    finally:
        w.close()
        kill_group(proc)
    text = (tmp_path / "train.log").read_text()
    assert " ERROR " not in text and "Traceback" not in text, text[-3000:]
