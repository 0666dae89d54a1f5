"""A run signed with key files, real processes: `train --keys DIR/learner` (learner and a local
actor) and `actor --keys DIR/a` on "another host". Every frame and status verifies, and a third
actor host holding its own keys cannot steer the fleet: its weights and control are refused.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

from dclpp_dist.runtime.status import read_status, verify_status
from dclpp_dist.transport.key_files import load_credentials
from dclpp_dist.transport.messages import (
    Control,
    Weights,
    decode_weights,
    encode_control,
    encode_weights,
)
from tests.conftest import _free_port
from tests.integration.test_forged_weights import FORGED_VERSION, deliver, rejections
from tests.runtime_helpers import (
    SMALL_MODEL,
    TINY,
    StatusWatcher,
    child_env,
    kill_group,
    spawn_cli,
)

pytestmark = pytest.mark.slow

RUN_ID = "keys"


def both_collect(w: StatusWatcher) -> bool:
    actors = w.actors()
    return (
        w.learner is not None
        and w.learner["env_steps"] > 0
        and len(actors) == 2
        and all(a["policy_version"] >= 0 and a["env_steps"] > 0 for a in actors)
    )


def test_a_run_signed_with_key_files_trains_and_an_actor_host_cannot_steer_it(tmp_path):
    keys = tmp_path / "keys"
    made = subprocess.run(
        [sys.executable, "-m", "dclpp_dist", "keys", "init", str(keys), "--actor-hosts", "a,b"],
        capture_output=True,
        text=True,
        env=child_env(),
        timeout=120,
    )
    assert made.returncode == 0, made.stderr
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    common = ["--run-id", RUN_ID, *TINY, *SMALL_MODEL, "--set", "sac.utd_ratio=0.1"]
    no_secret = ["env", "-u", "DCLPP_SECRET"]
    train = spawn_cli(
        [
            "train",
            "--listen",
            endpoint,
            "--actors",
            "1",
            "--run-dir",
            str(tmp_path / "run"),
            "--env-steps",
            "1000000",
            "--keys",
            str(keys / "learner"),
            *common,
        ],
        tmp_path / "train.log",
        no_secret,
    )
    actor_log = tmp_path / "actor.log"
    actor = spawn_cli(
        ["actor", "--connect", endpoint, "--actors", "1", "--keys", str(keys / "a"), *common],
        actor_log,
        no_secret,
    )
    w = None
    try:
        # Three processes start on a loaded machine: open the watcher once the learner listens.
        train_log = tmp_path / "train.log"
        deadline = time.monotonic() + 240
        while "learner listening" not in train_log.read_text():
            assert time.monotonic() < deadline and train.poll() is None, train_log.read_text()
            time.sleep(0.5)
        w = StatusWatcher(endpoint, RUN_ID)
        assert w.wait_for(both_collect, 180), (
            json.dumps(w.latest)[-2000:] + actor_log.read_text()[-2000:]
        )
        steps = w.learner["env_steps"]
        assert w.wait_for(lambda w: w.learner["env_steps"] > steps, 60), w.learner
        # Every real frame and status verified: nothing was rejected.
        assert w.learner["rejected_by_reason"] == {}, w.learner
        assert w.learner["actors_alive"] == 2, w.learner

        host_b = load_credentials(keys / "b", "actor")
        wk, ck = w.keys.weights(), w.keys.control()
        key = w.keys.status("learner", 0)
        item = None
        sub = w.bus.subscribe(key, capacity=2)
        try:
            item = sub.recv(timeout_s=10.0)
        finally:
            sub.close()
        assert item is not None
        # The learner's status is sealed with its key: anyone with learner.pub can check it.
        assert verify_status(read_status(item[1]), host_b.learner_check(RUN_ID, key))
        real = decode_weights(
            w.bus.query(w.keys.weights_latest(), timeout_s=5.0),
            check=host_b.learner_check(RUN_ID, wk),
        )
        pid = {a["id"]: a["pid"] for a in w.actors()}
        # Host b signs with its own key: weights that would outrank every genuine frame, and
        # the message that would make every actor exit.
        forged = Weights(FORGED_VERSION, 0.5, True, dict(real.arrays), epoch=2**63 - 1)
        deliver(
            w,
            wk,
            encode_weights(forged, seal=host_b.seal(RUN_ID, wk)),
            actor_log,
            "weights",
            "unknown_sender",
        )
        finish = Control(True, 0, 0, run_finished=True, epoch=real.epoch, counter=2**62)
        deliver(
            w,
            ck,
            encode_control(finish, seal=host_b.seal(RUN_ID, ck)),
            actor_log,
            "control",
            "unknown_sender",
        )
        n_weights = rejections(actor_log, "weights")
        assert w.wait_for(
            lambda w: any(a["weights_rejected"] == n_weights for a in w.actors()), 10
        ), w.actors()
        w.pump(2.0)
        actors = w.actors()
        assert len(actors) == 2 and {a["id"]: a["pid"] for a in actors} == pid, actors
        assert all(0 <= a["policy_version"] < FORGED_VERSION for a in actors), actors
        assert train.poll() is None and actor.poll() is None
    finally:
        if w is not None:
            w.close()
        kill_group(actor)
        kill_group(train)
    for path in (tmp_path / "train.log", actor_log):
        text = path.read_text()
        assert "Traceback" not in text and "not authenticated" not in text, text[-3000:]
    assert os.stat(keys / "a" / "actor.key").st_mode & 0o777 == 0o600
