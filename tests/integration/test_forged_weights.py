"""Broken weights on a real run's weights key: a real actor rejects each, counts it, lives on."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from dclpp_dist.transport import codec
from dclpp_dist.transport.auth import Credentials
from dclpp_dist.transport.messages import (
    Kind,
    Weights,
    decode_weights,
    encode_transitions,
    encode_weights,
)
from tests.conftest import _free_port
from tests.integration.test_hostile import make_chunk
from tests.runtime_helpers import (
    SMALL_MODEL,
    TINY,
    StatusWatcher,
    kill_group,
    learner_args,
    spawn_cli,
)

pytestmark = pytest.mark.slow

RUN_ID = "forged"
FORGED_VERSION = 10**9
"""Far above anything the learner reaches in a test: adopting it would show at once."""


def weights_cases(real: Weights) -> list[tuple[str, bytes, str]]:
    """(case, payload, the actor's expected reason) of every broken weights frame."""
    names = sorted(real.arrays)
    first = names[0]
    meta = {
        "version": FORGED_VERSION,
        "motion_lambda": 0.5,
        "warm_start_done": True,
        "epoch": real.epoch,
        "counter": 0,
    }

    def forged(**arrays) -> dict:
        return {**real.arrays, **arrays}

    def weights(arrays, **changes) -> bytes:
        return codec.encode(Kind.WEIGHTS, {**meta, **changes}, arrays)

    good = weights(forged())
    nan = real.arrays[first].copy()
    nan.reshape(-1)[0] = np.nan
    inf = real.arrays[names[-1]].copy()
    inf.reshape(-1)[-1] = -np.inf
    schema = bytearray(good)
    schema[4] = codec.SCHEMA_VERSION + 1
    old_build = bytearray(good)
    old_build[4] = 2  # the build before seals
    missing = {n: a for n, a in real.arrays.items() if n != first}
    rng = np.random.default_rng(1)
    return [
        ("random bytes", rng.bytes(4096), "bad_magic"),
        ("truncated", good[: len(good) // 3], "truncated"),
        ("unknown schema version", bytes(schema), "unknown_schema"),
        ("a frame of an older build", bytes(old_build), "old_schema"),
        ("a transition chunk", encode_transitions(make_chunk(0)), "wrong_kind"),
        ("version as text", weights(forged(), version=str(FORGED_VERSION)), "bad_version"),
        ("motion_lambda 2", weights(forged(), motion_lambda=2.0), "bad_meta"),
        ("NaN parameter", weights(forged(**{first: nan})), "non_finite"),
        ("-Inf parameter", weights(forged(**{names[-1]: inf})), "non_finite"),
        (
            "wrong shape",
            weights(forged(**{first: np.zeros((*real.arrays[first].shape, 2), np.float32)})),
            "bad_shape",
        ),
        (
            "float64 parameter",
            weights(forged(**{first: real.arrays[first].astype(np.float64)})),
            "bad_dtype",
        ),
        ("a parameter missing", weights(missing), "missing_array"),
        ("an extra parameter", weights(forged(evil=np.zeros(4, np.float32))), "unexpected_array"),
        (
            "tagged, but the run has no secret",
            encode_weights(
                Weights(FORGED_VERSION, 0.5, True, dict(real.arrays)),
                seal=Credentials(secret=b"x" * 32).seal(RUN_ID, f"dclpp/{RUN_ID}/weights"),
            ),
            "unexpected_tag",
        ),
        ("oversized", codec.MAGIC + bytes(codec.MAX_BYTES), "oversized"),
    ]


def rejections(log_path: Path, what: str, reason: str | None = None) -> int:
    """How many `rejected <what>` lines the actor log holds (for `reason`, if given)."""
    tail = f"rejected {what}: {reason}\n" if reason else f"rejected {what}: "
    return log_path.read_text().count(tail)


def deliver(
    w: StatusWatcher,
    key: str,
    payload: bytes,
    log_path: Path,
    what: str,
    reason: str,
    tries: int = 3,
    wait_s: float = 3.0,
) -> None:
    """Put `payload` until the actor logs one more rejection for `reason` (the weights channel
    keeps only the newest frame, so a learner publish may displace a forged one)."""
    before = rejections(log_path, what, reason)
    # A large frame takes seconds to cross a loaded box: one more second per 8 MiB.
    wait_s += len(payload) / 2**23
    for _ in range(tries):
        w.bus.put(key, payload)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            if rejections(log_path, what, reason) > before:
                return
            time.sleep(0.05)
    raise AssertionError(
        f"the actor never logged 'rejected {what}: {reason}':\n" + log_path.read_text()[-3000:]
    )


def start_run(tmp: Path, run_id: str, prefix: list[str]):
    """A real learner and one real actor process, and a status watcher that saw both."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    # A small learner at a low update-to-data ratio: one slowed by a busy machine does not hold
    # inserts and pause collection (the paper's networks at 0.5 updates/s on a loaded box did).
    common = ["--run-id", run_id, *TINY, *SMALL_MODEL, "--set", "sac.utd_ratio=0.1"]
    # The learner publishes weights once, at start (the actor fetches them by query): a periodic
    # publish landing in the actor's one-frame weights slot before it polls displaces a forged
    # frame. A 64 MiB one, slow to cross a loaded box, was displaced on all 3 tries in a CI run.
    quiet = ["--set", "transport.weights_every_updates=1000000000"]
    quiet += ["--set", "transport.weights_every_s=1000000"]
    learner = spawn_cli(
        learner_args(endpoint, tmp / "run", *common, *quiet),
        tmp / "learner.log",
        prefix,
    )
    actor = spawn_cli(
        ["actor", "--connect", endpoint, "--actors", "1", *common], tmp / "actor.log", prefix
    )
    return endpoint, learner, actor


def actor_has_weights(w: StatusWatcher) -> bool:
    actors = w.actors()
    return (
        w.learner is not None
        and len(actors) == 1
        and actors[0]["policy_version"] >= 0
        and actors[0]["env_steps"] > 0
    )


def test_actor_rejects_broken_weights_and_keeps_its_policy(tmp_path):
    endpoint, learner, actor = start_run(tmp_path, RUN_ID, ["env", "-u", "DCLPP_SECRET"])
    actor_log = tmp_path / "actor.log"
    w = StatusWatcher(endpoint, RUN_ID)
    try:
        assert w.wait_for(actor_has_weights, 120), (
            json.dumps(w.latest)[-2000:] + actor_log.read_text()[-2000:]
        )
        pid = w.actors()[0]["pid"]
        real = decode_weights(w.bus.query(w.keys.weights_latest(), timeout_s=5.0))
        cases = weights_cases(real)
        for case, payload, reason in cases:
            with pytest.raises(codec.CodecError) as err:  # the frames are what they claim
                decode_weights(payload, {n: a.shape for n, a in real.arrays.items()})
            assert err.value.reason == reason, case
        for _case, payload, reason in cases:
            deliver(w, w.keys.weights(), payload, actor_log, "weights", reason)
        logged = rejections(actor_log, "weights")
        assert logged >= len(cases)

        assert w.wait_for(
            lambda w: w.actors() and w.actors()[0]["weights_rejected"] >= logged, 10
        ), json.dumps(w.actors())
        a = w.actors()[0]
        assert a["weights_rejected"] == logged, a
        assert 0 <= a["policy_version"] < FORGED_VERSION, a
        assert a["pid"] == pid and actor.poll() is None, "the actor died or was restarted"
        assert learner.poll() is None

        # Control: the same path with well-formed weights is adopted (an unauthenticated run
        # trusts anyone who can reach it), so the rejections above were about the defects.
        w.bus.put(
            w.keys.weights(),
            encode_weights(
                Weights(FORGED_VERSION, 0.5, False, dict(real.arrays), epoch=real.epoch)
            ),
        )
        assert w.wait_for(
            lambda w: w.actors() and w.actors()[0]["policy_version"] == FORGED_VERSION, 10
        ), w.actors()
        assert w.actors()[0]["pid"] == pid
    finally:
        w.close()
        kill_group(actor)
        kill_group(learner)
    for path in (tmp_path / "learner.log", actor_log):
        text = path.read_text()
        assert "Traceback" not in text, text[-3000:]
        # No secret: each command warns once that the run is unauthenticated.
        assert text.count("messages are not authenticated") == 1, text[-3000:]
