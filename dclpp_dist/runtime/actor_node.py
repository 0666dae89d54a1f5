"""Actor node: runs an `Actor` against a bus — weights and control in, transition chunks out.

The actor waits while no learner is alive (so nothing is sent into the void), fetches
`weights/latest` whenever a learner (re)appears, obeys the learner's pause signal, and sends
every chunk reliably with a per-incarnation sequence number.

It also waits while the learner is silent: no control message (the learner sends one every
0.5 s) for `learner_silent_s`. A learner busy elsewhere (a checkpoint) or cut off by a
partition reads nothing, and a reliable put into a full link blocks; Zenoh cannot close a link
while a put waits on it, so after a partition that outlived the lease the actor would stay
frozen until `wait_before_close`. Waiting first keeps what is queued small.

With credentials (`transport.auth`) it seals its chunks and statuses, believes weights and
control only when sealed by the learner, and refuses a control message that is not newer, by
(epoch, counter), than the last it took (`replayed`) or older than the lineage of its weights
(`stale_epoch`): a captured pause or `run_finished` sent again does nothing. It collects only
once it heard the live learner's epoch, which every chunk names (`learner_epoch`), and takes
`run_finished` only from the learner incarnation whose weights it holds. Without credentials
none of this is checked: anyone could forge a fresh message anyway.

Flow control (`runtime/credit.py`): a chunk goes out only within the ingest credit the learner
grants its stream in control messages (`transport.credit_chunks` beyond what it decoded;
`credit_chunks` here is only what it may send before the first grant). Without
credit the actor holds the chunk, does not step, and its status says `mode` "waiting_credit";
the held chunk goes out as soon as a control grants it. A chunk cut at a lineage change is
held the same way (at most two are held: while one is, the actor does not step, so the next
cut is empty). `close` sends what is held and the partial chunk without waiting for credit, at
most two chunks beyond the window once per actor life: waiting could hold up a stopping actor
whose learner is gone, and one reliable put of a bounded backlog does not block for long.
"""

from __future__ import annotations

import collections
import logging
import secrets as pysecrets
import time
from typing import Any

import numpy as np

from dclpp_dist.runtime.actor import Actor, Chunk
from dclpp_dist.runtime.credit import FIRST_WINDOW_CHUNKS, IngestCredit
from dclpp_dist.runtime.status import RateMeter, StatusPublisherState, encode_status
from dclpp_dist.transport.auth import Credentials, credentials_of
from dclpp_dist.transport.codec import CodecError
from dclpp_dist.transport.keys import KeyFormatError, Keys
from dclpp_dist.transport.messages import (
    MessageError,
    TransitionChunk,
    decode_control,
    decode_weights,
    encode_transitions,
)

log = logging.getLogger("dclpp.actor")

IDLE_SLEEP_S = 0.005
WEIGHTS_QUERY_TIMEOUT_S = 2.0
LEARNER_SILENT_S = 2.0
"""No control message for this long [s] (4 of the learner's 0.5 s periods): collection waits."""
CREDIT_CHUNKS = FIRST_WINDOW_CHUNKS
"""Chunks sent before the learner grants any (`runtime/credit.py` says why it is 1)."""
WAITING_CREDIT = "waiting_credit"
"""Status `mode` while a chunk waits for ingest credit (otherwise the actor's own mode)."""
WAITING_NOTICE_EVERY_S = 30.0
"""While no learner is alive the actor says so at once, then this often [s], with the endpoint:
an actor started before its learner (or pointed at the wrong host) must not wait silently."""


class ActorNode:
    """One actor's side of a run over any `Bus`."""

    def __init__(
        self,
        run_id: str,
        bus,
        actor: Actor,
        *,
        status_every_s: float = 1.0,
        secret: bytes | None = None,
        credentials: Credentials | None = None,
        learner_silent_s: float | None = LEARNER_SILENT_S,
        endpoint: str = "",
        clock=time.monotonic,
        alive_token=None,
        credit_chunks: int | None = CREDIT_CHUNKS,
    ):
        """`alive_token`: the token `identity.claim_actor_id` declared (None: declare the bare
        `alive/actor/<id>`, as serial mode and tests do); the node closes it."""
        self.bus = bus
        self.actor = actor
        self.keys = Keys(run_id)
        self.credentials = credentials if credentials is not None else credentials_of(secret)
        """None: an unauthenticated run (anyone who reaches the endpoint is believed)."""
        self.status_every_s = status_every_s
        self.incarnation = pysecrets.randbits(63)
        self.seq = 0
        self.transitions_sent = 0
        self.credit = None if credit_chunks is None else IngestCredit(credit_chunks)
        """None: every chunk goes out at once (serial mode: the learner drains every loop)."""
        self._held: collections.deque[Chunk] = collections.deque()
        """Chunks waiting for ingest credit, oldest first."""
        self.paused = False
        self.run_finished = False
        """The learner said the run reached its target: the actor's process may exit."""
        self.learner_alive = False
        self.learner_epoch = 0
        """The newest learner epoch heard (weights or control); every chunk names it."""
        self._epoch_heard = False
        """Whether weights or control of the live learner came since it (re)appeared."""
        self._control_mark: tuple[int, int] | None = None
        """(epoch, counter) of the last control taken (credentials only)."""
        self.learner_silent_s = learner_silent_s
        """None: never wait for a silent learner (serial mode: one loop, no network)."""
        self._control_heard: float | None = None
        """Monotonic time of the last valid control message; None before the first."""
        self.learner_silent = False
        self.endpoint = endpoint
        """Where this actor looks for its learner (the connect endpoints), for the notices."""
        self._clock = clock
        self._waiting_since: float | None = None
        self._waiting_told: float = float("-inf")
        self.weights_rejected = 0
        self.control_rejected = 0
        self._expected_shapes = actor.policy.weight_shapes()
        self._status = StatusPublisherState(run_id=run_id, role="actor", id=actor.actor_id)
        self._rate = RateMeter()
        # -inf, not 0: monotonic time starts near 0 at boot (0 is not due on a fresh machine).
        self._status_time = float("-inf")
        self._weights = bus.subscribe(self.keys.weights(), capacity=1, newest_only=True)
        self._control = bus.subscribe(self.keys.control(), capacity=4, newest_only=True)
        self._learner = bus.watch_alive(self.keys.learner_alive_all())
        self._live_epochs: set[int] = set()
        """Epochs on the live learner tokens (`alive/learner/0/<epoch>`); empty: none carry one
        (an older learner build), and lineage is judged by (epoch, version) alone."""
        self._token = (
            alive_token
            if alive_token is not None
            else bus.declare_alive(self.keys.alive("actor", actor.actor_id))
        )

    def _check(self, key: str):
        creds = self.credentials
        return None if creds is None else creds.learner_check(self.keys.run_id, key)

    def _seal(self, key: str):
        creds = self.credentials
        return None if creds is None else creds.seal(self.keys.run_id, key)

    def _on_weights_frame(self, payload: bytes | None) -> None:
        if payload is None:
            return
        try:
            # Query replies too are checked against `weights`: the learner seals for that key.
            w = decode_weights(
                payload, self._expected_shapes, check=self._check(self.keys.weights())
            )
        except CodecError as exc:
            self.weights_rejected += 1
            log.warning("actor %d rejected weights: %s", self.actor.actor_id, exc.reason)
            return
        if not self._of_live_lineage(w.epoch):
            # Not a live learner's lineage (a gone incarnation, or a new one whose token has
            # not arrived yet: its weights are fetched when it does). Not a rejection.
            log.debug("actor %d: ignored weights of epoch %d", self.actor.actor_id, w.epoch)
            return
        self._heard(w.epoch)
        cut = self.actor.on_weights(
            w, w.warm_start_done, switch_lineage=w.epoch == self._followed_epoch()
        )
        if cut is not None and self.learner_alive:
            self.send(cut)

    def _receive(self) -> None:
        item = None
        while (nxt := self._weights.try_recv()) is not None:
            item = nxt
        if item is not None:
            self._on_weights_frame(item[1])
        while (nxt := self._control.try_recv()) is not None:
            self._on_control_frame(nxt[1], self.keys.control())

    def _on_control_frame(self, payload: bytes, key: str) -> None:
        """A control message from `key` (`control`, or the reply to `run/finished`, sealed for
        that key): checked, then its pause and run_finished taken; rejections are counted."""
        try:
            control = decode_control(payload, check=self._check(key))
            if not self._of_live_lineage(control.epoch):
                # No live learner has this lineage: a gone incarnation's (or a capture).
                raise MessageError("stale_epoch", f"control of epoch {control.epoch}, not live")
            self._fresh(control)
        except CodecError as exc:
            self.control_rejected += 1
            log.warning("actor %d rejected control: %s", self.actor.actor_id, exc.reason)
            return
        self._control_heard = time.monotonic()
        if self.credit is not None and control.epoch == self.learner_epoch:
            # Only the learner the chunks are sealed for grants them (not a lingering old one).
            self.credit.on_control(
                control.epoch, control.credits, self.actor.actor_id, self.incarnation, self.seq
            )
        if control.pause != self.paused:
            # Observers see every pause and resume, even one shorter than a status period.
            self._status_time = float("-inf")
        self.paused = control.pause
        if control.run_finished and self._finish_believed(control):
            self.run_finished = True

    def _followed_epoch(self) -> int | None:
        """The lineage this actor follows: the newest live learner token's epoch, whatever its
        number (a learner resumed on another host may have a lower one); None without tokens
        that carry one."""
        return max(self._live_epochs) if self._live_epochs else None

    def _of_live_lineage(self, epoch: int) -> bool:
        """Whether a frame of `epoch` may be taken: it is a live learner's (or tokens carry no
        epoch, and the older (epoch, version) rule decides alone)."""
        return not self._live_epochs or epoch in self._live_epochs

    def _heard(self, epoch: int) -> None:
        followed = self._followed_epoch()
        if followed is not None and epoch == followed:
            self.learner_epoch = epoch  # may go down: the live learner's number rules
        else:
            self.learner_epoch = max(self.learner_epoch, epoch)
        self._epoch_heard = True

    def _fresh(self, control) -> None:
        """Take `control`'s (epoch, counter), or MessageError if it is not fresh (credentials
        only: without them a forger needs no old message)."""
        if self.credentials is None:
            self._heard(control.epoch)
            return
        mark = (control.epoch, control.counter)
        if self._control_mark is not None and mark[0] != self._control_mark[0]:
            if mark[0] == self._followed_epoch():
                self._control_mark = None  # the live learner's lineage: its counters start anew
        newest = max(self._control_mark or (0, 0), (self.learner_epoch, -1))
        followed = mark[0] == self._followed_epoch()
        if not followed and (
            mark[0] < newest[0] or (self.actor.has_weights and mark[0] < self.actor.policy_epoch)
        ):
            raise MessageError("stale_epoch", f"control of epoch {mark[0]}")
        if self._control_mark is not None and mark <= self._control_mark:
            raise MessageError("replayed", f"control {mark} after {self._control_mark}")
        self._control_mark = mark
        self._heard(control.epoch)

    def _finish_believed(self, control) -> bool:
        """Whether `run_finished` comes from the learner whose weights this actor holds (with
        credentials; a fresh actor fed a past incarnation's last message must not exit)."""
        if self.credentials is None:
            return True
        if self.actor.has_weights and control.epoch == self.actor.policy_epoch:
            return True
        log.warning(
            "actor %d: ignored run_finished of learner epoch %d (its weights are of epoch %s)",
            self.actor.actor_id,
            control.epoch,
            self.actor.policy_epoch if self.actor.has_weights else "none",
        )
        return False

    def _check_learner(self) -> None:
        tokens = self._learner.alive()
        alive = bool(tokens)
        epochs = set()
        for key in tokens:
            try:
                epoch = self.keys.parse_learner_epoch(key)
            except KeyFormatError:
                continue
            if epoch is not None:
                epochs.add(epoch)
        # A token of a new epoch is a new incarnation even if the old token has not gone yet
        # (a restart within Zenoh's lease): fetch its weights as on any (re)appearance.
        new_lineage = bool(epochs - self._live_epochs)
        self._live_epochs = epochs
        if alive and (not self.learner_alive or new_lineage):
            self.learner_alive = True  # a chunk cut by a new lineage goes to this learner
            self._control_heard = None  # a new link: silence is measured from its first control
            self._epoch_heard = False  # maybe another incarnation: hear its epoch first
            if self.credit is not None:
                # What was in flight may be lost (a partition): it would never be acknowledged.
                self.credit.reset(self.seq)
            log.info("actor %d: learner is up, fetching weights", self.actor.actor_id)
            self._on_weights_frame(
                self.bus.query(self.keys.weights_latest(), WEIGHTS_QUERY_TIMEOUT_S)
            )
            # A learner that finished while this actor was away (partitioned, reconnecting,
            # restarting) and still lingers answers this; one still training does not.
            finished = self.bus.query(self.keys.run_finished(), WEIGHTS_QUERY_TIMEOUT_S)
            if finished is not None:
                self._on_control_frame(finished, self.keys.run_finished())
        self.learner_alive = alive
        self._notice_waiting(alive)

    def _notice_waiting(self, alive: bool) -> None:
        """Say that the actor waits for a learner, at once and every WAITING_NOTICE_EVERY_S."""
        if alive:
            self._waiting_since = None
            return
        now = self._clock()
        if self._waiting_since is None:
            self._waiting_since, self._waiting_told = now, float("-inf")
        if now - self._waiting_told >= WAITING_NOTICE_EVERY_S:
            self._waiting_told = now
            where = f" on {self.endpoint}" if self.endpoint else ""
            log.warning(
                "actor %d: waiting for a learner of run %r%s (%.0f s so far)",
                self.actor.actor_id,
                self.keys.run_id,
                where,
                now - self._waiting_since,
            )

    @property
    def learner_unheard_s(self) -> float:
        """Seconds since this actor last saw a learner alive (or since it started); 0 while one
        is: the status says how long an actor has been waiting, not only its stderr."""
        if self.learner_alive or self._waiting_since is None:
            return 0.0
        return round(max(0.0, self._clock() - self._waiting_since), 1)

    def _check_silence(self) -> None:
        """`learner_silent`: the learner is alive and has sent no control for `learner_silent_s`.
        Before its first control message nothing is known, so no wait; with no learner alive the
        actor waits for one anyway (`_check_learner`)."""
        if not self.learner_alive:
            self.learner_silent = False
            return
        silent = (
            self.learner_silent_s is not None
            and self._control_heard is not None
            and time.monotonic() - self._control_heard > self.learner_silent_s
        )
        if silent != self.learner_silent:
            if silent:
                log.info(
                    "actor %d: no control from the learner for %.1f s; collection waits",
                    self.actor.actor_id,
                    self.learner_silent_s,
                )
            else:
                log.info(
                    "actor %d: the learner is heard again; collection goes on", self.actor.actor_id
                )
        self.learner_silent = silent

    @property
    def waiting_credit(self) -> bool:
        """A chunk waits for ingest credit: the actor does not step meanwhile."""
        return bool(self._held)

    def send(self, chunk: Chunk) -> None:
        """Send `chunk` now if the ingest credit allows it, else hold it (`send_held`)."""
        self._held.append(chunk)
        self.send_held()

    def send_held(self) -> int:
        """Send the held chunks the credit allows, in order; returns how many went out."""
        sent = 0
        while self._held and (self.credit is None or self.credit.allows(self.seq)):
            self._put(self._held.popleft())
            sent += 1
        # No status at each change (unlike pause): under overload it changes with every grant,
        # and more statuses would only add to the learner's load. The periodic one tells.
        return sent

    def _put(self, chunk: Chunk) -> None:
        key = self.keys.transitions(self.actor.actor_id)
        frame = encode_transitions(
            TransitionChunk.from_arrays(
                self.actor.actor_id,
                self.incarnation,
                self.seq,
                chunk.first_transition_index,
                chunk.arrays,
                episodes=[_jsonable(e) for e in chunk.episodes],
                policy_epoch=chunk.policy_epoch,
                learner_epoch=self.learner_epoch,
            ),
            seal=self._seal(key),
        )
        self.bus.put(key, frame)
        self.seq += 1
        self.transitions_sent += chunk.length

    def status_fields(self) -> dict[str, Any]:
        return dict(
            env_steps=self.actor.env_steps,
            env_steps_per_s=self._rate.update(self.actor.env_steps),
            episodes=self.actor.episodes,
            policy_version=self.actor.policy_version,
            policy_epoch=self.actor.policy_epoch,
            task_seed=getattr(getattr(self.actor.env, "_task", None), "seed", None),
            transitions_sent=self.transitions_sent,
            incarnation=self.incarnation,
            mode=WAITING_CREDIT if self.waiting_credit else self.actor.mode,
            paused=self.paused,
            learner_alive=self.learner_alive,
            learner_silent=self.learner_silent,
            learner_unheard_s=self.learner_unheard_s,
            run_finished=self.run_finished,
            weights_rejected=self.weights_rejected,
            control_rejected=self.control_rejected,
        )

    def publish_status(self, reliable: bool = False) -> None:
        self._status_time = time.monotonic()
        put = self.bus.put if reliable else self.bus.put_latest
        key = self.keys.status("actor", self.actor.actor_id)
        put(key, encode_status(self._status.message(**self.status_fields()), seal=self._seal(key)))

    def poll(self) -> bool:
        """One round: receive, then one env step unless waiting; returns whether it stepped."""
        self._check_learner()
        self._receive()
        self._check_silence()
        stepped = False
        # With credentials a chunk names the live learner's epoch: hear it first.
        heard = self._epoch_heard or self.credentials is None
        if self._held and self.learner_alive and heard:
            self.send_held()
        if (
            self.learner_alive
            and heard
            and not self.paused
            and not self.learner_silent
            and not self.waiting_credit
        ):
            chunk = self.actor.step()
            stepped = True
            if chunk is not None:
                self.send(chunk)
        if time.monotonic() - self._status_time >= self.status_every_s:
            self.publish_status()
        return stepped

    def close(self) -> None:
        """Send what was collected (held chunks too, past the credit: see the module's
        docstring), then withdraw from the bus."""
        chunk = self.actor.flush()
        if chunk is not None:
            self._held.append(chunk)
        while self._held:
            chunk = self._held.popleft()
            if self.learner_alive:
                self._put(chunk)
        # A last status with the final counters, so observers can account for every transition.
        self.publish_status(reliable=True)
        for h in (self._weights, self._control, self._learner, self._token):
            h.close()


def _jsonable(summary: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in summary.items():
        if isinstance(v, np.generic):
            v = v.item()
        out[k] = v
    return out
