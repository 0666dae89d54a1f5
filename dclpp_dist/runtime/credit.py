"""Ingest credits, the actor's side: which chunk seq it may send now (flow control).

The learner grants every stream (actor_id, incarnation) it knows `granted_seq` = the next seq
it expects of it + a window (`Control.credits`, every 0.5 s), so an actor has at most a window
of chunks in flight beyond what the learner decoded. An actor without credit holds its chunk
and stops stepping: overload slows actors down, instead of filling Zenoh's queues until a
blocked put closes the link and loses what was queued.

The rules, all bounded by `window` chunks beyond the actor's own next seq. That window is
what an actor may send before the learner knows its stream (`FIRST_WINDOW_CHUNKS`, 1): a whole
fleet starting at once, or reconnecting to a restarted learner, then puts one chunk per actor
into the learner's queue, not a full grant each (256 actors with 8 each, 2,048 chunks against a
256-chunk queue, stalled the links at the start of `bench fleet --actors 256` until one closed
and 7 chunks were lost). The learner's grants are as large as its own window:
- before any control, and for a stream a control does not list, the last limit stands
  (initially seq < window): a new stream sends its first window before the learner knows it;
- a control of another learner epoch (a restarted learner, which knows the stream only once a
  chunk of it arrives, or from an older checkpoint) resets the limit to seq + window, else its
  stale grant would stop the actor for good; so does `reset` (the learner came back after a
  partition: chunks in flight then may have been lost, and would never be acknowledged);
- a control without the field (a learner that grants nothing) lifts the limit until one with
  it arrives.

    credit = IngestCredit()                 # window FIRST_WINDOW_CHUNKS
    credit.on_control(control.epoch, control.credits, actor_id, incarnation, seq)
    if credit.allows(seq):
        send(chunk)
"""

from __future__ import annotations

from collections.abc import Iterable

FIRST_WINDOW_CHUNKS = 1
"""Chunks a stream may send beyond its next seq while no grant of the learner covers it."""


class IngestCredit:
    """The send limit of one stream (seq < `limit`), from the learner's grants."""

    def __init__(self, window: int = FIRST_WINDOW_CHUNKS, seq: int = 0):
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self.window = window
        self.limit = seq + window
        """Chunks with seq below this may be sent."""
        self.epoch: int | None = None
        """Learner epoch whose grants `limit` follows; None before the first control."""
        self.granting = True
        """False after a control without credits (an older learner): nothing is held back."""

    def allows(self, seq: int) -> bool:
        """Whether the chunk numbered `seq` may be sent now."""
        return not self.granting or seq < self.limit

    def on_control(
        self,
        epoch: int,
        credits: Iterable[tuple[int, int, int]] | None,
        actor_id: int,
        incarnation: int,
        seq: int,
    ) -> None:
        """Take the grants of a control message of learner `epoch`; `seq`: the next to send."""
        if credits is None:
            self.granting = False
            return
        if not self.granting:
            self.granting = True
            self.limit = seq + self.window
        if self.epoch is None:
            self.epoch = epoch  # the first learner heard: the initial window was for it
        elif epoch != self.epoch:
            self.epoch = epoch
            self.limit = seq + self.window
        for a, i, granted in credits:
            if a == actor_id and i == incarnation:
                # Grants of one epoch only grow; an older one arriving late changes nothing.
                self.limit = max(self.limit, granted)

    def reset(self, seq: int) -> None:
        """A fresh window beyond `seq` (the learner reappeared: what was in flight may be lost)."""
        self.limit = seq + self.window
