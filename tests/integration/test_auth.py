"""An authenticated run of real processes: it trains, and frames without the run's seal are refused.

The learner takes the secret from $DCLPP_SECRET, the actor from a secret file: both sources.
Run-secret mode: a holder of the secret can still act as the learner (key files prevent that,
`test_keys.py`), but a frame sealed for another run, key or learner epoch is refused.
"""

from __future__ import annotations

import collections
import json
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import pytest

from dclpp_dist.transport import codec
from dclpp_dist.transport.auth import Credentials
from dclpp_dist.transport.messages import (
    Control,
    TransitionSpec,
    Weights,
    decode_control,
    decode_transitions,
    decode_weights,
    encode_control,
    encode_transitions,
    encode_weights,
)
from tests.conftest import _free_port
from tests.integration.test_forged_weights import (
    FORGED_VERSION,
    actor_has_weights,
    deliver,
    rejections,
)
from tests.integration.test_hostile import REJECTED_LINE, make_chunk
from tests.runtime_helpers import (
    SMALL_MODEL,
    TINY,
    StatusWatcher,
    kill_group,
    learner_args,
    spawn_cli,
)

pytestmark = pytest.mark.slow

RUN_ID = "auth"
SECRET = b"0123456789abcdef0123456789abcdef"
WRONG = b"fedcba9876543210fedcba9876543210"
CREDS, WRONG_CREDS = Credentials(secret=SECRET), Credentials(secret=WRONG)


def sealed(creds, key, run_id=RUN_ID):
    return None if creds is None else creds.seal(run_id, key)


def checked(creds, key):
    return None if creds is None else creds.learner_check(RUN_ID, key)


@dataclass
class AuthRun:
    learner: object
    actor: object
    watcher: StatusWatcher
    learner_log: Path
    actor_log: Path
    injected: collections.Counter = field(default_factory=collections.Counter)
    """Reason -> frames the tests put that the learner must reject: its counters match this."""


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("auth")
    secret_file = tmp / "secret"
    secret_file.write_bytes(SECRET + b"\n")
    os.chmod(secret_file, 0o600)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    common = [
        "--run-id",
        RUN_ID,
        *TINY,
        *SMALL_MODEL,  # see test_forged_weights
        "--set",
        "sac.utd_ratio=0.1",
    ]
    learner = spawn_cli(
        learner_args(endpoint, tmp / "run", *common),
        tmp / "learner.log",
        ["env", f"DCLPP_SECRET={SECRET.decode()}"],
    )
    actor = spawn_cli(
        [
            "actor",
            "--connect",
            endpoint,
            "--actors",
            "1",
            *common,
            "--set",
            f"transport.secret_file={secret_file}",
        ],
        tmp / "actor.log",
        ["env", "-u", "DCLPP_SECRET"],
    )
    watcher = StatusWatcher(endpoint, RUN_ID)
    try:
        yield AuthRun(learner, actor, watcher, tmp / "learner.log", tmp / "actor.log")
    finally:
        watcher.close()
        kill_group(actor)
        kill_group(learner)


def test_authenticated_run_trains_and_tags_its_frames(run):
    w = run.watcher
    assert w.wait_for(lambda w: actor_has_weights(w) and w.learner["env_steps"] > 0, 120), (
        json.dumps(w.latest)[-2000:] + run.actor_log.read_text()[-2000:]
    )
    steps, updates = w.learner["env_steps"], w.learner["updates"]
    assert w.wait_for(
        lambda w: w.learner["env_steps"] > steps and w.learner["updates"] > updates, 60
    ), w.learner
    # Every real frame verified: the only rejections are the ones the tests injected.
    assert w.learner["rejected_by_reason"] == dict(run.injected), w.learner

    weights = w.bus.query(w.keys.weights_latest(), timeout_s=5.0)
    assert decode_weights(weights, check=checked(CREDS, w.keys.weights())).version >= 0
    for creds, reason in ((None, "unexpected_tag"), (WRONG_CREDS, "bad_tag")):
        with pytest.raises(codec.CodecError) as err:
            decode_weights(weights, check=checked(creds, w.keys.weights()))
        assert err.value.reason == reason
    control = w.bus.subscribe(w.keys.control(), capacity=4)
    try:
        item = control.recv(timeout_s=10.0)
    finally:
        control.close()
    assert item is not None, "no control message within 10 s"
    control_msg = decode_control(item[1], check=checked(CREDS, w.keys.control()))
    assert control_msg.epoch == w.learner["policy_epoch"] and control_msg.counter > 0
    with pytest.raises(codec.CodecError) as err:
        decode_control(item[1])
    assert err.value.reason == "unexpected_tag"

    for path in (run.learner_log, run.actor_log):
        text = path.read_text()
        assert "not authenticated" not in text and "Traceback" not in text, text[-3000:]


def test_transitions_without_the_runs_tag_are_rejected(run):
    w = run.watcher
    assert w.wait_for(lambda w: w.learner is not None, 120)
    key = w.keys.transitions(0)
    epoch = w.learner["policy_epoch"]
    # Claims the real actor's id and key; sealed for the live learner's epoch unless noted.
    chunk = replace(make_chunk(seq=0, actor_id=0), learner_epoch=epoch)
    signed = encode_transitions(chunk, seal=sealed(CREDS, key))
    tampered = bytearray(signed)
    tampered[-40] ^= 0x01  # the tag's last bytes: it no longer matches
    frames = [
        (encode_transitions(chunk), "missing_tag"),
        (encode_transitions(chunk, seal=sealed(WRONG_CREDS, key)), "bad_tag"),
        (bytes(tampered), "bad_tag"),
        (
            encode_transitions(
                replace(chunk, seq=1, first_transition_index=10), seal=sealed(WRONG_CREDS, key)
            ),
            "bad_tag",
        ),
        # The same secret, another run: the seal binds the run id and the key.
        (encode_transitions(chunk, seal=sealed(CREDS, key, run_id="other-run")), "bad_tag"),
        (encode_transitions(chunk, seal=sealed(CREDS, w.keys.transitions(1))), "bad_tag"),
    ]
    for payload, reason in frames:  # the frames are what they claim
        with pytest.raises(codec.CodecError) as err:
            decode_transitions(
                payload, TransitionSpec(), key_actor_id=0, check=CREDS.actor_check(RUN_ID, key)
            )
        assert err.value.reason == reason
    # Sealed right, but for a learner incarnation that is not the live one (a capture).
    stale = replace(chunk, learner_epoch=epoch - 1)
    frames.append((encode_transitions(stale, seal=sealed(CREDS, key)), "stale_epoch"))
    for payload, reason in frames:
        w.bus.put(key, payload)
        run.injected[reason] += 1
    expected = dict(run.injected)
    assert w.wait_for(lambda w: w.learner["rejected_by_reason"] == expected, 60), w.learner
    w.pump(1.5)
    assert w.learner["rejected_by_reason"] == expected, w.learner
    assert w.learner["messages_rejected"] == sum(expected.values()), w.learner
    logged = collections.Counter(r for _, r in REJECTED_LINE.findall(run.learner_log.read_text()))
    # The counters above count every rejection; the log says each reason at least once, at most
    # once per 10 s (runtime/log_limit.py).
    assert set(logged) == set(run.injected), logged
    assert all(1 <= n <= run.injected[r] for r, n in logged.items()), logged
    assert run.learner.poll() is None


def test_actor_refuses_forged_weights_and_control(run):
    w = run.watcher
    assert w.wait_for(actor_has_weights, 120), json.dumps(w.latest)[-2000:]
    pid = w.actors()[0]["pid"]
    wk, ck = w.keys.weights(), w.keys.control()
    real = decode_weights(
        w.bus.query(w.keys.weights_latest(), timeout_s=5.0), check=checked(CREDS, wk)
    )
    forged = Weights(FORGED_VERSION, 0.5, True, dict(real.arrays), epoch=real.epoch)
    tampered = bytearray(encode_weights(forged, seal=sealed(CREDS, wk)))
    tampered[-40] ^= 0x01
    for payload, reason in (
        (encode_weights(forged), "missing_tag"),
        (encode_weights(forged, seal=sealed(WRONG_CREDS, wk)), "bad_tag"),
        (bytes(tampered), "bad_tag"),
        (encode_weights(forged, seal=sealed(CREDS, wk, run_id="other-run")), "bad_tag"),
    ):
        deliver(w, wk, payload, run.actor_log, "weights", reason)
    pause = Control(pause=True, learner_updates=0, learner_inserts=0, epoch=real.epoch)
    for payload, reason in (
        (encode_control(pause), "missing_tag"),
        (encode_control(pause, seal=sealed(WRONG_CREDS, ck)), "bad_tag"),
        # Sealed with the run's secret, but older than what the actor took: a capture.
        (encode_control(pause, seal=sealed(CREDS, ck)), "replayed"),
        (
            encode_control(
                replace(pause, epoch=real.epoch - 1, counter=10**9, run_finished=True),
                seal=sealed(CREDS, ck),
            ),
            "stale_epoch",
        ),
    ):
        deliver(w, ck, payload, run.actor_log, "control", reason)
    n_weights = rejections(run.actor_log, "weights")
    n_control = rejections(run.actor_log, "control")

    def counted(w):
        actors = w.actors()
        return bool(actors) and (actors[0]["weights_rejected"], actors[0]["control_rejected"]) == (
            n_weights,
            n_control,
        )

    assert w.wait_for(counted, 10), w.actors()
    a = w.actors()[0]
    assert 0 <= a["policy_version"] < FORGED_VERSION, a
    assert a["pid"] == pid and run.actor.poll() is None, "the actor died or was restarted"

    assert not a["paused"], a
    # Control: the same weights with the run's seal are adopted, so the seal made the
    # difference. (Any holder of the secret can do this; with key files only the learner can.)
    w.bus.put(w.keys.weights(), encode_weights(forged, seal=sealed(CREDS, wk)))
    assert w.wait_for(
        lambda w: w.actors() and w.actors()[0]["policy_version"] == FORGED_VERSION, 10
    ), w.actors()
    assert w.actors()[0]["weights_rejected"] == n_weights
    assert "Traceback" not in run.actor_log.read_text()
