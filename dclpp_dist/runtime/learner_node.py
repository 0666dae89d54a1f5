"""Learner node: drains transition chunks from a bus into replay, trains, publishes weights.

`poll()` does one round: drain received chunks (outside the transport's delivery thread),
at most one SAC update when the rate limiter allows it, then the periodic duties (weights,
control, status, checkpoint). The node owns no process or signal handling; `learner_main`
and serial mode drive it.

With credentials (`transport.auth`) it seals weights, control and its status, and takes only
sealed transitions and actor statuses: a chunk sealed for another learner epoch (captured
before a restart) is refused, streams and ledger entries are kept apart by their signer, and an
actor id counts as a member only once an authenticated status spoke for it (liveliness tokens
carry no signature). Its dedup state goes into every checkpoint, so a resumed learner refuses
what it had taken before.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from dclpp_dist.config import STATE_DIM, VARIANT_CHANNELS, Config
from dclpp_dist.learning.replay import drain_prefetch
from dclpp_dist.learning.snapshot import save_snapshot
from dclpp_dist.runtime.identity import AUTO_ID_LOW
from dclpp_dist.runtime.ingest import Ingested, IngestThread, Inline
from dclpp_dist.runtime.log_limit import WarnEvery
from dclpp_dist.runtime.progress import Start, log_run_scalars
from dclpp_dist.runtime.status import (
    RateMeter,
    StatusError,
    StatusPublisherState,
    encode_status,
    read_status,
    verify_status,
)
from dclpp_dist.transport.auth import Credentials, credentials_of
from dclpp_dist.transport.codec import CodecError
from dclpp_dist.transport.keys import KeyFormatError, Keys
from dclpp_dist.transport.messages import (
    Control,
    Credit,
    SequenceTracker,
    TransitionSpec,
    Weights,
    decode_transitions,
    encode_control,
    encode_weights,
)
from dclpp_dist.transport.sent_ledger import SentLedger

log = logging.getLogger("dclpp.learner")

MAX_CHUNKS_PER_POLL = 64
DRAIN_BYTES_PER_POLL = 16 * 2**20
"""Frames one drain decodes at most [bytes]: 64 chunks of 50 b0 transitions are ~7 MB."""
TRANSITIONS_CAPACITY = 256
"""Received chunks the learner's subscription queues (`transport.transitions_queue_bytes`
bounds their bytes); the ingest credits of all actors together stay within it, so Zenoh never
holds a put back because this queue is full."""
CONTROL_EVERY_S = 0.5
CREDIT_RENEW_MIN_S = 0.02
"""Control goes out early, at most this often [s], once half the granted credit was decoded:
renewed only every CONTROL_EVERY_S, credits capped a fleet at window x chunk / 0.5 s per
actor (5,900 t/s for 8 actors of window 8, a third of what the same learner ingested)."""
RECENT_EPISODES = 100
LOG_EVERY_UPDATES = 100
LEDGER_EVERY_S = 1.0
"""How often actor statuses are read into the sent ledger and departed streams judged [s]."""
TAIL_GRACE_S = 10.0
"""Seconds after an actor left before what it sent but never arrived counts as lost."""
RUN_SCALARS_EVERY_S = 10.0
"""Period of the status figures in the scalar logger (`run/*`) [s]."""
MAX_VOUCHED = 65_536
"""Actor ids remembered as spoken for by an authenticated status (oldest forgotten first)."""
MAX_UNREPLACED = 4_096
"""Departed drawn ids remembered until a new drawn id replaces one (oldest forgotten first)."""


def next_epoch(previous: int) -> int:
    """A lineage id above `previous` and above every earlier incarnation's: milliseconds of
    wall-clock time, so that a learner killed before its first checkpoint is outranked too."""
    return max(int(previous) + 1, time.time_ns() // 1_000_000)


def health_path(checkpoint_path: Path) -> Path:
    """`step_N.pt` -> `step_N.health.json`: the learner's optimiser health at that checkpoint."""
    return Path(checkpoint_path).with_suffix(".health.json")


def write_health(checkpoint_path: Path, health: dict[str, float]) -> Path:
    import json

    from dclpp_dist.atomic import write_atomic

    path = health_path(checkpoint_path)
    text = json.dumps(health, indent=1, sort_keys=True, allow_nan=True)
    write_atomic(path, lambda f: f.write(text.encode()))
    return path


def chunk_to_tensordict(chunk) -> TensorDict:
    """A transition chunk as a TorchRL-style TensorDict of batch size [T]."""
    t = chunk.n_transitions
    # Decoded arrays are read-only views of the received frame: copy once into tensors.
    done = np.logical_or(chunk.terminated, chunk.truncated)
    return TensorDict(
        {
            "points": torch.tensor(chunk.points),
            "state": torch.tensor(chunk.state),
            "action": torch.tensor(chunk.action),
            "policy_version": torch.tensor(chunk.policy_version),
            "next": {
                "points": torch.tensor(chunk.next_points),
                "state": torch.tensor(chunk.next_state),
                "reward": torch.tensor(chunk.reward).reshape(t, 1),
                "terminated": torch.tensor(chunk.terminated).reshape(t, 1),
                "truncated": torch.tensor(chunk.truncated).reshape(t, 1),
                "done": torch.from_numpy(done).reshape(t, 1),
            },
        },
        batch_size=[t],
    )


class LearnerNode:
    """The learner's side of a run over any `Bus`."""

    def __init__(
        self,
        cfg: Config,
        bus,
        learner,
        replay,
        limiter,
        run_dir: str | Path,
        *,
        secret: bytes | None = None,
        credentials: Credentials | None = None,
        counters: dict[str, Any] | None = None,
        scalar_logger=None,
        collect_only: bool = False,
        ingest_thread: bool = False,
        epoch: int | None = None,
    ):
        self.cfg = cfg
        # Benchmarks only (`bench scaling`): insert but never update nor pause collection.
        self.collect_only = collect_only
        # ingest_thread: decode and validate chunks on a thread of their own; off (the default,
        # `transport.ingest_thread`), the training thread does it between updates.
        self.bus = bus
        self.learner = learner
        self.replay = replay
        # A CUDA graph is captured with no replay sample in flight (prefetch threads drained).
        learner.before_capture = lambda: drain_prefetch(replay)
        self.limiter = limiter
        self.run_dir = Path(run_dir)
        self.credentials = credentials if credentials is not None else credentials_of(secret)
        """None: an unauthenticated run (anyone who reaches the endpoint is believed)."""
        self.scalar_logger = scalar_logger
        self.keys = Keys(cfg.run.run_id)
        self.spec = TransitionSpec(
            n_bins=cfg.observation.n_bins,
            channels=VARIANT_CHANNELS[cfg.observation.variant],
            state_dim=STATE_DIM,
            max_transitions=max(cfg.transport.chunk_transitions, 1) * 4,
        )
        self._max_frame_bytes = self.spec.max_frame_bytes()
        self._warn_rejected = WarnEvery(log)
        c = counters or {}
        self.env_steps = int(c.get("env_steps", 0))
        self.episodes = int(c.get("episodes", 0))
        self._gap_lost = int(c.get("transitions_lost", 0))
        """Lost in gaps of sequence numbers (and every loss of earlier sessions)."""
        self.ledger = SentLedger(grace_s=TAIL_GRACE_S)
        # Periodic jobs start due: -inf, not 0 (monotonic time starts near 0 at boot).
        self._ledger_time = float("-inf")
        self.messages_rejected = int(c.get("messages_rejected", 0))
        self.rejected_by_reason: collections.Counter = collections.Counter(
            c.get("rejected_by_reason", {})
        )
        self.actor_restarts = int(c.get("actor_restarts", 0))
        # Wall time summed over every session of the run (a resume continues the sum).
        self._wall_time_before_s = float(c.get("wall_time_s", 0.0))
        self._started = time.monotonic()
        self.start_counts = Start(env_steps=self.env_steps, updates=learner.updates)
        """Counters at this incarnation's start: its rates and ETAs count only its own work."""
        self.epoch = epoch if epoch is not None else next_epoch(int(c.get("learner_epoch", -1)))
        """This incarnation's weights lineage (see `Weights.epoch`): `lineage.take_epoch`'s,
        recorded in the run directory; else (benchmarks, tests) above the counters' one."""
        self.warm_start_done = bool(c.get("warm_start_done", False)) or (
            self.episodes >= cfg.run.warmup_episodes
        )
        self.next_checkpoint = (self.env_steps // cfg.run.checkpoint_every_env_steps + 1) * (
            cfg.run.checkpoint_every_env_steps
        )
        self.tracker = SequenceTracker()
        restored = self.tracker.load_state(c.get("dedup"))
        if restored:
            log.info("dedup state of %d streams restored from the checkpoint", restored)
        self._frames_sent = 0
        self._decoded_since_control = 0
        """Chunks accepted since the last control: half the granted credit renews it early."""
        self._renew_after = 1
        """Chunks whose decoding renews the credits early (half of all granted windows)."""
        """Weights and control frames this incarnation sent (their `counter`)."""
        self._counter_lock = threading.Lock()
        """`run/finished` replies take counters on the transport's thread."""
        self._known_actors: set[int] = set()
        """Every actor id that was a member in this incarnation (who the linger waits for)."""
        self._told_finished: set[int] = set()
        """Actor ids whose status said they heard that the run finished."""
        self._vouched: collections.OrderedDict[int, None] = collections.OrderedDict()
        """Actor ids an authenticated status spoke for (membership needs one, with credentials)."""
        self._members: set[int] = set()
        self._members_generation: int | None = None
        self._departed: set[int] = set()
        self._unreplaced: collections.OrderedDict[int, None] = collections.OrderedDict()
        """Drawn ids that left the run and no new drawn id has replaced yet, oldest first."""
        self._other_learners: set[Any] = set()
        """Epochs of other learners heard publishing status in this run (warned once each)."""
        self.recent_outcomes: collections.deque = collections.deque(maxlen=RECENT_EPISODES)
        self.recent_lag: collections.deque = collections.deque(maxlen=1000)
        self.paused = False
        self.finished = False
        # Set by the process shell once it stops (signal or target): departures are expected.
        self.ending = False
        self.failed: str | None = None
        """Why the run stopped early (a non-finite value), else None."""
        self.nonfinite_seen: str | None = None
        self._latest_weights_frame: bytes | None = None
        self.policy_version = 0
        self._weights_updates = -1
        self._weights_time = float("-inf")
        self._control_time = float("-inf")
        self._status_time = float("-inf")
        self._scalars_time = float("-inf")
        self._update_rate = RateMeter()
        self._insert_rate = RateMeter()
        self._status = StatusPublisherState(run_id=cfg.run.run_id, role="learner", id=0)

        self._chunks = bus.subscribe(
            self.keys.transitions_all(),
            capacity=TRANSITIONS_CAPACITY,
            max_bytes=cfg.transport.transitions_queue_bytes,
        )
        self._ingest = (IngestThread if ingest_thread else Inline)(self._chunks, self._decode)
        self._pending: list[TensorDict] = []
        self._pending_rows = 0
        """Chunks accepted in the current drain, inserted together at its end."""
        self._backlog: Ingested | None = None
        """A received chunk held back by the rate limiter (inserted once the learner catches up)."""
        self._serving = bus.serve(self.keys.weights_latest(), lambda: self._latest_weights_frame)
        self._serving_finished = bus.serve(self.keys.run_finished(), self._run_finished_frame)
        self._alive = bus.watch_alive(self.keys.alive_all())
        self._statuses = bus.subscribe(self.keys.status_all(), capacity=4096, newest_only=True)
        # The epoch rides on the token: actors follow the live learner's lineage, whatever
        # its number (`ActorNode.live_epochs`).
        self._token = bus.declare_alive(self.keys.learner_alive(self.epoch))
        self.publish_weights()

    # ---- inputs ------------------------------------------------------------------------------

    def _reject(self, reason: str, key: str) -> None:
        """Count every rejection; log one line per reason per WARN_EVERY_S at most."""
        self.messages_rejected += 1
        self.rejected_by_reason[reason] += 1
        self._warn_rejected(reason, "rejected message on %s: %s", key[:200], reason)

    def _decode(self, key: str, payload: bytes) -> Ingested:
        """Parse, authenticate, validate, copy into tensors: the ingest thread's work."""
        creds = self.credentials
        try:
            actor_id = self.keys.parse_transitions(key)
            check = None if creds is None else creds.actor_check(self.keys.run_id, key)
            # The size first: a frame no valid chunk can be is refused before its seal is hashed
            # (a forged 64 MiB frame would cost the training thread ~0.1 s to verify).
            chunk = decode_transitions(
                payload,
                self.spec,
                key_actor_id=actor_id,
                check=check,
                max_bytes=self._max_frame_bytes,
            )
        except KeyFormatError:
            return Ingested(key, reason="bad_key", nbytes=len(payload))
        except CodecError as exc:
            return Ingested(key, reason=exc.reason, nbytes=len(payload))
        if creds is not None and chunk.learner_epoch != self.epoch:
            # Sealed for another incarnation: captured before a restart, or from a learner
            # that is not this one. (Unsealed chunks prove nothing either way.)
            stale = chunk.learner_epoch < self.epoch
            reason = "stale_epoch" if stale else "wrong_epoch"
            return Ingested(key, reason=reason, nbytes=len(payload))
        return Ingested(key, chunk=chunk, td=chunk_to_tensordict(chunk), nbytes=len(payload))

    def _accept(self, item: Ingested) -> int:
        key, chunk = item.key, item.chunk
        if item.reason:
            self._reject(item.reason, key)
            return 0
        verdict = self.tracker.observe(
            chunk.actor_id,
            chunk.incarnation,
            chunk.seq,
            chunk.first_transition_index,
            chunk.n_transitions,
            chunk.sender,
        )
        if not verdict.accepted:
            self._reject(verdict.reason, key)
            return 0
        if verdict.lost:
            self._gap_lost += verdict.lost
            log.warning(
                "actor %d: %d transitions lost before seq %d",
                chunk.actor_id,
                verdict.lost,
                chunk.seq,
            )
        self._pending.append(item.td)
        self._pending_rows += item.td.shape[0]
        self._decoded_since_control += 1
        n = chunk.n_transitions
        self.env_steps += n
        if chunk.policy_epoch == self.epoch:
            # Versions of an earlier incarnation's lineage are not comparable with ours.
            lags = self.policy_version - chunk.policy_version[chunk.policy_version >= 0]
            self.recent_lag.extend(int(x) for x in lags)
        for episode in chunk.episodes:
            self.episodes += 1
            self.recent_outcomes.append(bool(episode.get("arrived", False)))
        if not self.warm_start_done and self.episodes >= self.cfg.run.warmup_episodes:
            self.warm_start_done = True
            log.info("warm start finished after %d episodes", self.episodes)
            self.publish_weights()
        return n

    def can_train(self) -> bool:
        """Whether replay holds a batch (after a resume without a replay snapshot it may not)."""
        rows = len(self.replay) + self._pending_rows
        return not self.collect_only and rows >= self.cfg.sac.batch_size

    def inserts_held(self) -> bool:
        """True while the learner lags the target by more than the UTD buffer and can catch up.

        Chunks then wait in the transport (actors pause); a learner that cannot train yet never
        holds them, or nothing would ever fill its replay.
        """
        return self.can_train() and self.limiter.collection_should_pause(
            self.learner.updates, self.env_steps
        )

    def drain(self, max_chunks: int = MAX_CHUNKS_PER_POLL) -> int:
        """Insert up to `max_chunks` waiting chunks, or DRAIN_BYTES_PER_POLL of frames, none
        while `inserts_held()`; returns the transitions inserted. A frame that failed to decode
        inserts nothing, so it is counted as rejected at once, held or not (a slow learner must
        not hide an attack)."""
        inserted = 0
        spent = 0
        try:
            for _ in range(max_chunks):
                if self._backlog is None:
                    self._backlog = self._ingest.try_get()
                if self._backlog is None or (not self._backlog.reason and self.inserts_held()):
                    break
                item, self._backlog = self._backlog, None
                inserted += self._accept(item)
                spent += item.nbytes
                if spent >= DRAIN_BYTES_PER_POLL:
                    break  # a flood of large (forged) frames costs one round this much at most
        finally:
            self._flush_pending()
        return inserted

    def _flush_pending(self) -> None:
        """One replay insert for the chunks accepted in this drain: TorchRL's `extend` costs
        ~0.3 ms a call whatever its size, so one per 50-row chunk halved ingest capacity."""
        if not self._pending:
            return
        pending, self._pending, self._pending_rows = self._pending, [], 0
        self.replay.extend(pending[0] if len(pending) == 1 else torch.cat(pending))

    def collection_paused(self) -> bool:
        """Whether actors should wait: the run is over, or inserts are held with a backlog.

        Actors stay paused until the held chunks are in, so the backlog never outgrows what
        they sent in one control period.
        """
        return self._target_reached() or (
            self.inserts_held() or (self._backlog is not None and self.can_train())
        )

    @property
    def last_metrics(self) -> dict[str, float]:
        """The latest update's metrics as floats (a host sync on CUDA; empty before any update)."""
        return self.learner.last_metrics()

    # ---- outputs -----------------------------------------------------------------------------

    def _seal(self, key: str):
        return None if self.credentials is None else self.credentials.seal(self.keys.run_id, key)

    def _next_counter(self) -> int:
        with self._counter_lock:
            self._frames_sent += 1
            return self._frames_sent - 1

    def credit_window(self, n_actors: int) -> int:
        """Chunks each of `n_actors` streams may have in flight: `transport.credit_chunks`, or
        fewer (at least 1) when all their windows together would overflow the receive queue."""
        fair = TRANSITIONS_CAPACITY // max(1, n_actors)
        return max(1, min(self.cfg.transport.credit_chunks, fair))

    def credits(self) -> tuple[Credit, ...]:
        """The ingest credits of the current members' newest streams (see `Control.credits`):
        the next seq expected of each + the window; a stream not yet received is not listed."""
        members = self.update_membership()
        window = self.credit_window(len(members))
        self._renew_after = max(1, window * len(members) // 2)
        out = []
        for ident in sorted(members):
            newest = self.tracker.newest(ident)
            if newest is not None:
                out.append(Credit(ident, newest[0], newest[1] + window))
        return tuple(out)

    def _control_frame(
        self, key: str, run_finished: bool, credits: tuple[Credit, ...] | None = None
    ) -> bytes:
        return encode_control(
            Control(
                pause=self.paused,
                learner_updates=self.learner.updates,
                learner_inserts=self.env_steps,
                run_finished=run_finished,
                epoch=self.epoch,
                counter=self._next_counter(),
                credits=self.credits() if credits is None else credits,
            ),
            seal=self._seal(key),
        )

    def _run_finished_frame(self) -> bytes | None:
        """The answer to `run/finished` (on the transport's thread): a control saying so, sealed
        for that key with a fresh counter, once the run reached its target; else no answer. It
        lists no credits (membership is the training thread's): actors keep their limits."""
        if not self.run_finished:
            return None
        return self._control_frame(self.keys.run_finished(), run_finished=True, credits=())

    def publish_weights(self) -> None:
        w = self.learner.policy_weights()
        self.policy_version = int(w.version)
        # Sealed for `weights`: the same frame answers `weights/latest` queries, and actors
        # check both against the `weights` key.
        frame = encode_weights(
            Weights(
                version=w.version,
                motion_lambda=w.motion_lambda,
                warm_start_done=self.warm_start_done,
                arrays=w.arrays,
                epoch=self.epoch,
                counter=self._next_counter(),
            ),
            seal=self._seal(self.keys.weights()),
        )
        self._latest_weights_frame = frame
        self._weights_updates = self.learner.updates
        self._weights_time = time.monotonic()
        self.bus.put_latest(self.keys.weights(), frame)

    def publish_control(self, reliable: bool = False) -> None:
        self._control_time = time.monotonic()
        self._decoded_since_control = 0
        # Latest-value state, republished every CONTROL_EVERY_S: it must never block the learner
        # behind a stalled link to one actor (a reliable put waits for queue space). Only the
        # last one, which may say that the run finished, is sent reliably.
        put = self.bus.put if reliable else self.bus.put_latest
        put(self.keys.control(), self._control_frame(self.keys.control(), self.run_finished))

    @property
    def run_finished(self) -> bool:
        """The run reached its env-step target: what control and status call `run_finished`.

        Not after a non-finite stop (`failed`), which also ends this loop (`finished`): actors
        told `run_finished` exit 0, and no restart policy (compose's `on-failure`, the local
        pool's) brings back a process that exited 0, so the learner a policy restarts would find
        none. They wait for the next learner instead, as for any learner that did not finish.
        """
        return self.finished and self.failed is None

    def update_membership(self) -> set[int]:
        """Ids of the actors alive now; an id that left and came back counts as a restart, and
        so does a new drawn id (>= `AUTO_ID_LOW`) while a drawn id that left is unreplaced.

        The set is kept from liveliness events: keys are re-read only after one.
        """
        generation = getattr(self._alive, "generation", None)
        if generation is not None and generation == self._members_generation:
            return self._members
        self._members_generation = generation
        members = set()
        for key in self._alive.alive():
            try:
                role, ident = self.keys.parse_alive(key)
            except KeyFormatError:
                continue
            if role == "actor" and (self.credentials is None or ident in self._vouched):
                members.add(ident)
        now = time.monotonic()
        self._known_actors |= members
        for ident in sorted(members - self._members):
            self.ledger.on_return(ident)
            if ident in self._departed:
                self.actor_restarts += 1
                self._departed.discard(ident)
                self._unreplaced.pop(ident, None)
                log.info("actor %d is back (restart #%d)", ident, self.actor_restarts)
            elif ident >= AUTO_ID_LOW and self._unreplaced:
                # A restarted drawn-id process (compose's restart policy) draws a new id.
                gone, _ = self._unreplaced.popitem(last=False)
                self.actor_restarts += 1
                log.info(
                    "actor %d replaced actor %d (restart #%d)", ident, gone, self.actor_restarts
                )
        for ident in self._members - members:
            self._departed.add(ident)
            if ident >= AUTO_ID_LOW:
                self._unreplaced[ident] = None
                while len(self._unreplaced) > MAX_UNREPLACED:
                    self._unreplaced.popitem(last=False)
            self.ledger.on_departure(ident, now)
            if self.finished or self.ending:
                log.info("actor %d left the run (the run is ending)", ident)
            else:
                log.warning("actor %d left the run", ident)
        self._members = members
        return members

    @property
    def transitions_lost(self) -> int:
        """Sent by actors and never inserted: sequence gaps plus the tails of departed streams."""
        return self._gap_lost + self.ledger.lost

    def read_ledger(self) -> int:
        """Read the actors' newest statuses, judge departed streams; returns the change of
        the tail loss."""
        while (item := self._statuses.try_recv()) is not None:
            self._on_status(*item)

        def next_index(actor_id: int, incarnation: int, sender: str) -> int | None:
            expected = self.tracker.expected(actor_id, incarnation, sender)
            return None if expected is None else expected[1]

        change = self.ledger.settle(next_index, time.monotonic())
        if change > 0:
            log.warning(
                "%d transitions sent by actors that left the run never arrived (%d lost in all)",
                change,
                self.transitions_lost,
            )
        return change

    def _check_other_learner(self, m: dict[str, Any]) -> None:
        """Warn (once per incarnation) when a learner other than this one publishes in the run.

        Two learners on one run id and one network share every key: each inserts the other's
        actors' chunks and the actors take weights from both lineages. Two compose stacks on
        the host network with the same run id and router port do this (the second router
        cannot bind, so the second stack joins the first's router).
        """
        epoch = m.get("policy_epoch")
        if epoch == self.epoch or epoch in self._other_learners:
            return
        self._other_learners.add(epoch)
        log.warning(
            "another learner is publishing in run %r (host %s, pid %s, epoch %s; this one is "
            "epoch %d): both take every actor's transitions and the actors take weights from "
            "both; give each run its own --run-id (compose: DCLPP_RUN_ID) and, on one host "
            "network, its own router port (DCLPP_ROUTER_PORT)",
            self.keys.run_id,
            m.get("host"),
            m.get("pid"),
            epoch,
            self.epoch,
        )

    def _on_status(self, key: str, payload: bytes) -> None:
        """One received status into the ledger: every field checked, a bad one counted as
        rejected (never raised); the actor's id is the key's."""
        try:
            role, ident = self.keys.parse_status(key)
        except KeyFormatError:
            self._reject("bad_key", key)
            return
        try:
            m = read_status(payload)
        except StatusError as exc:
            if role == "actor":  # a learner's key is no input: what is on it is never counted
                self._reject(exc.reason, key)
            return
        if role == "learner" and m["role"] == role and m["run_id"] == self.keys.run_id:
            self._check_other_learner(m)
        if role != "actor":
            return  # a learner's: its own, or another's (warned about above)
        if m["role"] != role or m["id"] != ident or m["run_id"] != self.keys.run_id:
            self._reject("key_mismatch", key)
            return
        sender = ""
        if self.credentials is not None:
            try:
                sender = verify_status(m, self.credentials.actor_check(self.keys.run_id, key))
            except StatusError as exc:
                self._reject(exc.reason, key)
                return
        if "incarnation" not in m:
            return  # an actor that predates the field: its stream cannot be named
        taken = self.ledger.on_status(
            ident, m["incarnation"], m["transitions_sent"], sender, m.get("status_seq")
        )
        if not taken:
            self._reject("replayed", key)
            return
        if m.get("run_finished") is True and self.run_finished:
            self._told_finished.add(ident)
        if self.credentials is not None and ident not in self._vouched:
            self._vouched[ident] = None
            while len(self._vouched) > MAX_VOUCHED:
                self._vouched.popitem(last=False)
            self._members_generation = None  # re-read the tokens: this id may be a member now

    def actors_alive(self) -> int:
        return len(self.update_membership())

    def status_fields(self) -> dict[str, Any]:
        now = time.monotonic()
        updates = self.learner.updates
        return dict(
            updates=updates,
            updates_per_s=self._update_rate.update(updates, now),
            env_steps=self.env_steps,
            transitions_per_s=self._insert_rate.update(self.env_steps, now),
            replay_size=len(self.replay),
            policy_version=self.policy_version,
            policy_epoch=self.epoch,
            actors_alive=self.actors_alive(),
            transitions_lost=self.transitions_lost,
            messages_rejected=self.messages_rejected,
            utd_ratio=updates / self.env_steps if self.env_steps else 0.0,
            utd_lag_updates=self.limiter.lag(updates, self.env_steps),
            utd_error_buffer_updates=self.limiter.error_buffer_updates,
            policy_lag_mean=float(np.mean(self.recent_lag)) if self.recent_lag else 0.0,
            episodes=self.episodes,
            success_rate_recent=(
                float(np.mean(self.recent_outcomes)) if self.recent_outcomes else 0.0
            ),
            warm_start_done=self.warm_start_done,
            actor_restarts=self.actor_restarts,
            paused_collection=self.paused,
            run_finished=self.run_finished,
            rejected_by_reason=dict(self.rejected_by_reason),
        )

    def publish_status(self, reliable: bool = False) -> dict[str, Any]:
        self._status_time = time.monotonic()
        message = self._status.message(**self.status_fields())
        put = self.bus.put if reliable else self.bus.put_latest
        key = self.keys.status("learner", 0)
        put(key, encode_status(message, seal=self._seal(key)))
        if self.scalar_logger is not None and (
            reliable or self._status_time - self._scalars_time >= RUN_SCALARS_EVERY_S
        ):
            self._scalars_time = self._status_time
            log_run_scalars(self.scalar_logger, message)
        return message

    # ---- checkpoints -------------------------------------------------------------------------

    def counters(self) -> dict[str, Any]:
        return dict(
            env_steps=self.env_steps,
            episodes=self.episodes,
            transitions_lost=self.transitions_lost,
            messages_rejected=self.messages_rejected,
            rejected_by_reason=dict(self.rejected_by_reason),
            actor_restarts=self.actor_restarts,
            warm_start_done=self.warm_start_done,
            wall_time_s=self.wall_time_s,
            learner_epoch=self.epoch,
            dedup=self.tracker.state(),
        )

    @property
    def wall_time_s(self) -> float:
        """Seconds this run has trained, over all its sessions."""
        return self._wall_time_before_s + time.monotonic() - self._started

    def nominal_step(self, final: bool) -> int:
        """The step a checkpoint is filed under: its interval boundary, or the run's target.

        Chunks make the inserted count overshoot boundaries by a few transitions; filing
        checkpoints under the boundary lets curves of different seeds line up (the exact count is
        kept in the checkpoint's counters).
        """
        target = self.cfg.run.env_steps
        if self.env_steps >= target:
            return target
        if final:
            return self.env_steps
        every = self.cfg.run.checkpoint_every_env_steps
        return self.env_steps // every * every

    def _log_and_check(self) -> None:
        """Log the window's metrics, then stop the run if anything went non-finite."""
        metrics = self.learner.last_metrics()
        if self.scalar_logger is not None:
            for name, value in metrics.items():
                self.scalar_logger.log_scalar(name, float(value), step=self.learner.updates)
        self._check_finite()

    def _check_finite(self) -> bool:
        """True when the run must stop: a non-finite value and `run.stop_on_nonfinite`."""
        problem = self.learner.nonfinite_problem()
        if problem is None:
            return False
        if not self.cfg.run.stop_on_nonfinite:
            what = problem.split(" after ")[0]  # warn once per kind of problem, not per window
            if self.nonfinite_seen is None or what != self.nonfinite_seen.split(" after ")[0]:
                log.warning("%s (run.stop_on_nonfinite=false: training goes on)", problem)
            self.nonfinite_seen = problem
            return False
        from dclpp_dist.learning.checkpoint import latest_checkpoint

        last = latest_checkpoint(self.run_dir)
        self.failed = (
            f"training stopped: {problem}; last good checkpoint: "
            f"{last if last is not None else 'none'}"
        )
        log.error("%s", self.failed)
        self.finished = True
        return True

    def train_once(self) -> None:
        # No host sync per update (CUDA): metrics are read only when they are logged.
        self.learner.update(self.replay.sample())
        if self.learner.updates % LOG_EVERY_UPDATES == 0:
            self._log_and_check()

    def catch_up(self) -> int:
        """Updates until the learner is within the UTD buffer of the target; returns how many.

        Inserts stop while the learner lags by more than the buffer, so this is at most one
        chunk's worth: every checkpoint then satisfies |updates - ratio x env_steps| <= buffer.
        """
        done = 0
        # `failed`, not `finished`: the final checkpoint catches up too, after the last drain
        # inserted what the actors had in flight when the target was reached.
        while (
            self.inserts_held()
            and self.failed is None
            and self.limiter.learner_may_update(self.learner.updates, self.env_steps)
        ):
            self.train_once()
            done += 1
        return done

    def checkpoint(self, final: bool = False) -> Path | None:
        """Catch up to the UTD buffer, then save; None when the catch-up hit a non-finite stop."""
        self.catch_up()
        if self.failed is not None:
            return None  # never save the broken state: the last good checkpoint stays newest
        weights = self.learner.policy_weights()
        health = self.learner.health()
        # The replay's rows are made durable first; the checkpoint records their state.
        path = save_snapshot(
            self.run_dir,
            self.nominal_step(final),
            {
                "policy": {name: torch.from_numpy(a) for name, a in weights.arrays.items()},
                "policy_version": weights.version,
                "motion_lambda": weights.motion_lambda,
                "variant": self.cfg.observation.variant,
                "config": self.cfg.to_dict(),
                "episodes": self.episodes,
                "counters": self.counters(),
                "learner": self.learner.state_dict(),
                "health": health,
            },
            self.replay,
        )
        write_health(path, health)
        log.info("checkpoint %s", path)
        return path

    # ---- the loop ----------------------------------------------------------------------------

    def _target_reached(self) -> bool:
        return self.env_steps >= self.cfg.run.env_steps

    def poll(self) -> bool:
        """One round; returns whether anything was inserted or trained."""
        inserted = self.drain()
        self.update_membership()
        updates, inserts = self.learner.updates, self.env_steps
        trained = False
        if self.can_train() and self.limiter.learner_may_update(updates, inserts):
            self.train_once()
            trained = True
            if self.finished:  # a non-finite value stopped the run
                return True
        now = time.monotonic()
        pause = self.collection_paused()
        since = now - self._control_time
        renew = self._decoded_since_control >= self._renew_after and since >= CREDIT_RENEW_MIN_S
        if pause != self.paused or since >= CONTROL_EVERY_S or renew:
            self.paused = pause
            self.publish_control()
        t = self.cfg.transport
        if self.learner.updates != self._weights_updates and (
            self.learner.updates - self._weights_updates >= t.weights_every_updates
            or now - self._weights_time >= t.weights_every_s
        ):
            self.publish_weights()
        if now - self._ledger_time >= LEDGER_EVERY_S:
            self._ledger_time = now
            self.read_ledger()
        if now - self._status_time >= t.status_every_s:
            self.publish_status()
        if self.env_steps >= self.next_checkpoint:
            if self._check_finite():
                return True
            self.checkpoint()
            every = self.cfg.run.checkpoint_every_env_steps
            self.next_checkpoint = (self.env_steps // every + 1) * every
        # The run ends on the serial protocol: within the UTD buffer of ratio x env steps (the
        # final checkpoint's catch-up on frozen data is bounded by it).
        if self._target_reached() and not self.inserts_held():
            self.finished = True
        return bool(inserted or trained)

    def close(self, final_checkpoint: bool = True) -> Path | None:
        """Final checkpoint (none after a non-finite stop), control and status, then withdraw;
        each step runs even when an earlier one raised (the first error is raised after)."""
        try:
            return self.finish(final_checkpoint)
        finally:
            self.withdraw()

    def finish(self, final_checkpoint: bool = True) -> Path | None:
        """Final checkpoint (none after a non-finite stop), then the final control and status,
        sent reliably; the node stays on the bus (`linger`, then `withdraw`). Each step runs
        even when an earlier one raised (the first error is raised after)."""
        path = None
        try:
            if final_checkpoint and self.failed is None and self._check_finite():
                final_checkpoint = False
            if final_checkpoint and self.failed is None:
                path = self.checkpoint(final=True)
        finally:
            self.paused = True
            try:
                self.publish_control(reliable=True)
            finally:
                self.publish_status(reliable=True)
        return path

    def awaiting_finish(self) -> set[int]:
        """Actors of this incarnation that have not yet said they heard the run finished."""
        return self._known_actors - self._told_finished

    def linger(self, linger_s: float, should_stop=lambda: False, sleep_s: float = 0.05) -> None:
        """After a finished run, stay up to `linger_s` repeating the final control (and answering
        `run/finished`) until every actor this incarnation knew said it heard it. An actor that
        was partitioned, reconnecting or restarting at the end hears it on its return; one that
        never returns costs the full `linger_s`, no more."""
        if not self.run_finished or linger_s <= 0:
            return
        started = time.monotonic()
        self.update_membership()
        self.read_ledger()
        waiting = self.awaiting_finish()
        if waiting:
            log.info(
                "run finished; staying up to %.0f s until actor(s) %s say they heard it",
                linger_s,
                _ids(waiting),
            )
        while waiting and not should_stop() and time.monotonic() - started < linger_s:
            now = time.monotonic()
            if now - self._control_time >= CONTROL_EVERY_S:
                self.publish_control()  # latest-value: never blocks on a partitioned actor
            if now - self._status_time >= self.cfg.transport.status_every_s:
                self.publish_status()
            if now - self._ledger_time >= LEDGER_EVERY_S / 4:
                self._ledger_time = now
                self.update_membership()
                self.read_ledger()
            waiting = self.awaiting_finish()
            time.sleep(sleep_s)
        if waiting:
            log.warning(
                "stopped waiting after %.0f s: actor(s) %s never said they heard the run "
                "finished (gone, or still cut off)",
                time.monotonic() - started,
                _ids(waiting),
            )

    def withdraw(self) -> None:
        """Leave the bus: subscriptions, queryables, the liveliness token (even when the ingest
        thread died); no replay prefetch thread outlives the node (one still sampling would draw
        from torch's global generator after the learner is gone)."""
        try:
            self._ingest.close()
            if hasattr(self.replay, "_futures_lock"):  # a TorchRL buffer (fakes in tests: not)
                drain_prefetch(self.replay)
        finally:
            for h in (
                self._chunks,
                self._statuses,
                self._serving,
                self._serving_finished,
                self._alive,
                self._token,
            ):
                h.close()


def _ids(idents: set[int], most: int = 8) -> str:
    shown = ", ".join(str(i) for i in sorted(idents)[:most])
    return shown + (f" and {len(idents) - most} more" if len(idents) > most else "")
