"""Synthetic actors for `bench fleet`: an ActorNode on the wire, replaying pre-made transitions.

A `SyntheticActor` does what `runtime.actor_node.ActorNode` does over its own bus session —
liveliness token, learner watch, `weights/latest` query when the learner appears, newest-only
weight and control subscriptions, reliable transition chunks with per-incarnation sequence
numbers within the learner's ingest credits (`runtime/credit.py`; status mode "waiting_credit"
while it has none), status once a second, HMAC on every frame when a secret is set — but instead of
stepping IR-SIM it replays a pool of valid transitions (`make_transition_pool`) at
`rate_steps_per_s`. `fleet_process_main` is the thin shell: one process holding many synthetic
actors, each with its own Zenoh client session, so that session count, liveliness and weight
fan-out are real.

    actor = SyntheticActor("run1", bus, 7, pool, rate_steps_per_s=100, chunk_transitions=50,
                           expected_shapes=shapes)
    while running:
        actor.poll(time.monotonic())
"""

from __future__ import annotations

import json
import logging
import os
import secrets as pysecrets
import signal
import socket
import time
from typing import Any

import numpy as np

from dclpp_dist.runtime.credit import FIRST_WINDOW_CHUNKS, IngestCredit
from dclpp_dist.runtime.status import RateMeter, StatusPublisherState, encode_status
from dclpp_dist.transport.auth import credentials_of
from dclpp_dist.transport.codec import CodecError
from dclpp_dist.transport.keys import Keys
from dclpp_dist.transport.messages import (
    TransitionChunk,
    TransitionSpec,
    decode_control,
    decode_weights,
    encode_transitions,
)

log = logging.getLogger("dclpp.fleet")

WEIGHTS_QUERY_TIMEOUT_S = 2.0
MAX_OWED_CHUNKS = 4
"""Unsent steps are capped at this many chunks: a stalled actor does not burst afterwards."""
CREDIT_CHUNKS = FIRST_WINDOW_CHUNKS
"""Chunks sent before the learner grants any (`runtime/credit.py` says why it is 1)."""
EPISODE_STEPS = 200
"""Length of a replayed episode [transitions]; its last transition is truncated."""
POOL_TRANSITIONS = 400
IDLE_SLEEP_S = 0.002
FLUSH_BEFORE_CLOSE_S = 0.5


def make_transition_pool(
    spec: TransitionSpec, n: int = POOL_TRANSITIONS, seed: int = 0
) -> dict[str, np.ndarray]:
    """`n` valid transitions of `spec`'s shapes (wire dtypes, finite, actions in [-1, 1])."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(0.0, 1.0, (n + 1, spec.n_bins, spec.channels)).astype(np.float32)
    state = rng.uniform(-1.0, 1.0, (n + 1, spec.state_dim)).astype(np.float32)
    truncated = np.zeros(n, np.bool_)
    truncated[EPISODE_STEPS - 1 :: EPISODE_STEPS] = True
    return {
        "policy_version": np.zeros(n, np.int64),
        "points": points[:-1],
        "state": state[:-1],
        "action": rng.uniform(-1.0, 1.0, (n, spec.action_dim)).astype(np.float32),
        "next_points": points[1:],
        "next_state": state[1:],
        "reward": rng.normal(0.0, 1.0, n).astype(np.float32),
        "terminated": np.zeros(n, np.bool_),
        "truncated": truncated,
    }


class SyntheticActor:
    """One synthetic actor over its own `Bus`; `poll(now)` does one round."""

    def __init__(
        self,
        run_id: str,
        bus,
        actor_id: int,
        pool: dict[str, np.ndarray],
        *,
        rate_steps_per_s: float,
        chunk_transitions: int,
        expected_shapes: dict[str, tuple[int, ...]] | None,
        secret: bytes | None = None,
        host: str | None = None,
        status_every_s: float = 1.0,
        credit_chunks: int | None = CREDIT_CHUNKS,
    ):
        self.bus = bus
        self.actor_id = actor_id
        self.keys = Keys(run_id)
        self.pool = pool
        self.rate_steps_per_s = float(rate_steps_per_s)
        self.chunk_transitions = int(chunk_transitions)
        self.credentials = credentials_of(secret)
        self.status_every_s = status_every_s
        self.incarnation = pysecrets.randbits(63)
        self.seq = 0
        self.transitions_sent = 0
        self.episodes = 0
        self.policy_version = -1
        self.warm_start_done = False
        self.paused = False
        self.held = False
        """Set by the bench (not the learner): stop sending, keep the session."""
        self.learner_alive = False
        self.learner_epoch = 0
        """Newest learner epoch heard: a sealed chunk names it (as a real actor's)."""
        self.weights_rejected = 0
        self.control_rejected = 0
        self.adopted: list[tuple[int, float]] = []
        """(version, wall time) of every weights version adopted."""
        self._owed = 0.0
        """Steps due at the offered rate and not sent yet [transitions]."""
        self.credit = None if credit_chunks is None else IngestCredit(credit_chunks)
        self.waiting_credit = False
        self._last_poll: float | None = None
        self._cursor = 0
        self._expected_shapes = expected_shapes
        self._status = StatusPublisherState(run_id=run_id, role="actor", id=actor_id)
        if host is not None:
            self._status.host = host
        self._rate = RateMeter()
        self._status_time = float("-inf")
        self._weights = bus.subscribe(self.keys.weights(), capacity=1, newest_only=True)
        self._control = bus.subscribe(self.keys.control(), capacity=4, newest_only=True)
        self._learner = bus.watch_alive(self.keys.learner_alive_all())
        self._token = bus.declare_alive(self.keys.alive("actor", actor_id))

    @property
    def mode(self) -> str:
        if self.waiting_credit:
            return "waiting_credit"
        return "policy" if self.warm_start_done else "pid"

    def on_weights_frame(self, payload: bytes | None) -> None:
        if payload is None:
            return
        try:
            w = decode_weights(payload, self._expected_shapes, check=self._check("weights"))
        except CodecError as exc:
            self.weights_rejected += 1
            log.warning("synthetic actor %d rejected weights: %s", self.actor_id, exc.reason)
            return
        self.learner_epoch = max(self.learner_epoch, w.epoch)
        if w.version != self.policy_version:
            self.adopted.append((w.version, time.time()))
        self.policy_version = w.version
        self.warm_start_done = w.warm_start_done

    def _receive(self) -> None:
        item = None
        while (nxt := self._weights.try_recv()) is not None:
            item = nxt
        if item is not None:
            self.on_weights_frame(item[1])
        while (nxt := self._control.try_recv()) is not None:
            try:
                control = decode_control(nxt[1], check=self._check("control"))
                self.learner_epoch = max(self.learner_epoch, control.epoch)
                if self.credit is not None and control.epoch == self.learner_epoch:
                    self.credit.on_control(
                        control.epoch, control.credits, self.actor_id, self.incarnation, self.seq
                    )
                pause = control.pause
                if pause != self.paused:
                    # A status on every pause and resume, as a real actor.
                    self._status_time = float("-inf")
                self.paused = pause
            except CodecError as exc:
                self.control_rejected += 1
                log.warning("synthetic actor %d rejected control: %s", self.actor_id, exc.reason)

    def _check(self, channel: str):
        if self.credentials is None:
            return None
        key = self.keys.weights() if channel == "weights" else self.keys.control()
        return self.credentials.learner_check(self.keys.run_id, key)

    def _check_learner(self) -> None:
        alive = bool(self._learner.alive())
        if alive and not self.learner_alive:
            if self.credit is not None:
                self.credit.reset(self.seq)  # what was in flight may have been lost
            self.on_weights_frame(
                self.bus.query(self.keys.weights_latest(), WEIGHTS_QUERY_TIMEOUT_S)
            )
        self.learner_alive = alive

    def next_chunk(self) -> TransitionChunk:
        """The next `chunk_transitions` of the pool (wrapping), as this incarnation's next chunk."""
        n, t = len(self.pool["reward"]), self.chunk_transitions
        rows = (self._cursor + np.arange(t)) % n
        arrays = {name: a[rows] for name, a in self.pool.items()}
        arrays["policy_version"] = np.full(
            t, self.policy_version if self.warm_start_done else -1, np.int64
        )
        ended = int(arrays["truncated"].sum() + arrays["terminated"].sum())
        episodes = [
            {
                "steps": EPISODE_STEPS,
                "arrived": bool((self.episodes + i) % 2),
                "collided": False,
                "left_world": False,
                "truncated": True,
                "mode": self.mode,
                "policy_version": self.policy_version,
            }
            for i in range(ended)
        ]
        self._cursor = (self._cursor + t) % n
        return TransitionChunk.from_arrays(
            self.actor_id,
            self.incarnation,
            self.seq,
            self.transitions_sent,
            arrays,
            episodes=episodes,
            learner_epoch=self.learner_epoch,
        )

    def send(self, chunk: TransitionChunk) -> None:
        key = self.keys.transitions(self.actor_id)
        seal = None if self.credentials is None else self.credentials.seal(self.keys.run_id, key)
        self.bus.put(key, encode_transitions(chunk, seal=seal))
        self.seq += 1
        self.transitions_sent += chunk.n_transitions
        self.episodes += len(chunk.episodes)

    def status_fields(self) -> dict[str, Any]:
        return dict(
            env_steps=self.transitions_sent,
            env_steps_per_s=self._rate.update(self.transitions_sent),
            episodes=self.episodes,
            policy_version=self.policy_version,
            transitions_sent=self.transitions_sent,
            incarnation=self.incarnation,
            mode=self.mode,
            paused=self.paused,
            learner_alive=self.learner_alive,
            weights_rejected=self.weights_rejected,
            control_rejected=self.control_rejected,
        )

    def publish_status(self, reliable: bool = False, now: float | None = None) -> None:
        self._status_time = time.monotonic() if now is None else now
        put = self.bus.put if reliable else self.bus.put_latest
        key = self.keys.status("actor", self.actor_id)
        seal = None if self.credentials is None else self.credentials.seal(self.keys.run_id, key)
        put(key, encode_status(self._status.message(**self.status_fields()), seal=seal))

    def poll(self, now: float) -> int:
        """One round at monotonic time `now`; returns the chunks sent."""
        self._check_learner()
        self._receive()
        dt = 0.0 if self._last_poll is None else now - self._last_poll
        self._last_poll = now
        sent = 0
        # Sealed chunks must name the learner's epoch: hear it first (weights or control).
        heard = self.credentials is None or self.learner_epoch > 0
        if self.learner_alive and heard and not self.paused and not self.held:
            cap = MAX_OWED_CHUNKS * self.chunk_transitions
            self._owed = min(self._owed + dt * self.rate_steps_per_s, cap)
            while self._owed >= self.chunk_transitions and self._allowed():
                self._owed -= self.chunk_transitions
                self.send(self.next_chunk())
                sent += 1
            # No status at each change: under overload it changes with every grant.
            self.waiting_credit = self._owed >= self.chunk_transitions
        if now - self._status_time >= self.status_every_s:
            self.publish_status(now=now)
        return sent

    def _allowed(self) -> bool:
        return self.credit is None or self.credit.allows(self.seq)

    def close(self) -> None:
        self.publish_status(reliable=True)
        for h in (self._weights, self._control, self._learner, self._token):
            h.close()


def fleet_process_main(
    cfg_dict: dict,
    index: int,
    actor_ids: list[int],
    connect: str,
    rate_steps_per_s: float,
    secret: bytes | None,
    ready,
    go,
    hold,
    holding,
    sent_counts,
    result_path: str,
) -> int:
    """One process of synthetic actors: each its own Zenoh client; runs until SIGTERM.

    `ready`/`go`/`hold`/`holding` are multiprocessing Events (imports done / open the sessions /
    stop sending / a whole round ran held, so `sent_counts` is final); `sent_counts` a shared
    array of transitions sent, indexed by position in `actor_ids`. On SIGTERM it writes a JSON
    result (sent counts, adoption times) to `result_path`.
    """
    from dclpp_dist.config import STATE_DIM, VARIANT_CHANNELS, config_from_dict
    from dclpp_dist.runtime import wiring
    from dclpp_dist.transport.zenoh_bus import ZenohBus

    wiring.set_actor_threads()
    wiring.setup_logging("WARNING")
    stopped = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopped.append(True))
    cfg = config_from_dict(cfg_dict)
    spec = TransitionSpec(
        n_bins=cfg.observation.n_bins,
        channels=VARIANT_CHANNELS[cfg.observation.variant],
        state_dim=STATE_DIM,
    )
    pool = make_transition_pool(spec, seed=cfg.run.seed + index)
    shapes = wiring.make_policy(cfg).weight_shapes()
    host = f"{socket.gethostname()}-fleet{index}"
    ready.set()
    while not go.wait(0.2):
        if stopped:
            return 0
    buses, actors = [], []
    try:
        for actor_id in actor_ids:
            if stopped:
                break
            bus = ZenohBus.open(
                "client", connect=[connect], wait_before_close_ms=cfg.transport.wait_before_close_ms
            )
            buses.append(bus)
            actors.append(
                SyntheticActor(
                    cfg.run.run_id,
                    bus,
                    actor_id,
                    pool,
                    rate_steps_per_s=rate_steps_per_s,
                    chunk_transitions=cfg.transport.chunk_transitions,
                    expected_shapes=shapes,
                    secret=secret,
                    host=host,
                    status_every_s=cfg.transport.status_every_s,
                    credit_chunks=FIRST_WINDOW_CHUNKS,
                )
            )
        while not stopped:
            held = hold.is_set()
            sent = 0
            for i, actor in enumerate(actors):
                actor.held = held
                n = actor.poll(time.monotonic())
                if n:
                    sent += n
                    sent_counts[i] = actor.transitions_sent
            if held and not holding.is_set():
                holding.set()
            elif not held and holding.is_set():
                holding.clear()
            if not sent:
                time.sleep(IDLE_SLEEP_S)
    finally:
        for actor in actors:
            actor.close()
        time.sleep(FLUSH_BEFORE_CLOSE_S)  # the last chunks and statuses still queued
        result = {
            "index": index,
            "pid": os.getpid(),
            "actors": {
                str(a.actor_id): {
                    "transitions_sent": a.transitions_sent,
                    "adopted": a.adopted,
                    "weights_rejected": a.weights_rejected,
                }
                for a in actors
            },
        }
        tmp = result_path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(result, f)
        os.replace(tmp, result_path)
        for bus in buses:
            bus.close()
    return 0
