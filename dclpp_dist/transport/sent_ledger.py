"""Sent ledger: transitions an actor says it sent that never arrived after its last chunk.

Sequence numbers (`SequenceTracker`) see a gap only when a later chunk of the same stream
arrives, so chunks lost after a stream's last received one are invisible to them: an actor that
leaves (killed, partitioned, its session closed with chunks still queued) takes that loss with
it. Each actor's status says how many transitions its incarnation sent; once the actor has left
the run and `grace_s` has passed (chunks still in flight arrive within it), the stream's tail

    tail_lost(stream) = max(0, transitions_sent(stream) - next_expected_index(stream))

is counted lost. The next expected index already skips the gaps that the tracker counted, so the
two counts never overlap; a chunk that still arrives later advances the index and the tail
shrinks by as much (nothing is counted twice). A stream the learner never received a chunk of
is not judged: its sent count may include what an earlier learner incarnation received. An
actor that comes back (a liveliness flap, not a restart: same incarnation) un-judges the stream
whose status it then publishes; the streams of a restarted actor's dead incarnations stay judged.
Streams are kept apart by the sender that sealed them, as in `SequenceTracker`: a status sealed
by one actor host never judges another's stream. A status whose `status_seq` is not above the
stream's newest is refused (`on_status` returns False): a captured status sent again never
un-judges a dead stream.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable

Stream = tuple[int, int, str]
"""(actor_id, incarnation, sender); the sender is "" when unsealed."""


class SentLedger:
    def __init__(self, grace_s: float = 10.0, max_streams: int = 4096):
        if grace_s < 0:
            raise ValueError(f"grace_s must be >= 0, got {grace_s}")
        self.grace_s = grace_s
        self._max_streams = max_streams
        self._sent: OrderedDict[Stream, int] = OrderedDict()
        """Newest `transitions_sent` an actor's status reported, per stream."""
        self._status_seq: dict[Stream, int] = {}
        """Newest `status_seq` taken, per stream."""
        self._due: dict[Stream, float] = {}
        """Streams of departed actors: the time from which their tail is judged."""
        self._tail: dict[Stream, int] = {}
        self._returned: set[int] = set()
        """Departed actors whose liveliness came back."""
        self.lost = 0
        """Transitions sent but never received, over the judged streams."""

    def on_status(
        self,
        actor_id: int,
        incarnation: int,
        transitions_sent: int,
        sender: str = "",
        status_seq: int | None = None,
    ) -> bool:
        """Take one status of a stream; False (nothing changed) for an older `status_seq`."""
        stream = (actor_id, incarnation, sender)
        if status_seq is not None:
            if status_seq <= self._status_seq.get(stream, -1):
                return False
            self._status_seq[stream] = status_seq
        # A counter only grows within an incarnation: an older status never lowers it.
        self._sent[stream] = max(int(transitions_sent), self._sent.get(stream, 0))
        if stream in self._due and actor_id in self._returned:
            del self._due[stream]  # this incarnation is alive after all
            self.lost -= self._tail.pop(stream, 0)
        self._sent.move_to_end(stream)
        while len(self._sent) > self._max_streams:
            old, _ = self._sent.popitem(last=False)
            self._due.pop(old, None)
            self._status_seq.pop(old, None)
            self._tail.pop(old, None)  # its loss stays counted in `lost`
        return True

    def on_departure(self, actor_id: int, now: float) -> None:
        """The actor left the run: judge every stream of it `grace_s` from now."""
        self._returned.discard(actor_id)
        for stream in self._sent:
            if stream[0] == actor_id:
                self._due[stream] = now + self.grace_s

    def on_return(self, actor_id: int) -> None:
        """The actor's id is alive again: the stream it publishes a status for is live."""
        self._returned.add(actor_id)

    def settle(self, next_expected_index: Callable[[int, int, str], int | None], now: float) -> int:
        """Re-judge the streams that are due; returns the change of `lost`.

        `next_expected_index(actor_id, incarnation, sender)`: the tracker's, None if unseen."""
        before = self.lost
        for stream, due in self._due.items():
            if now < due:
                continue
            expected = next_expected_index(*stream)
            if expected is None:
                continue
            tail = max(0, self._sent[stream] - expected)
            self.lost += tail - self._tail.get(stream, 0)
            self._tail[stream] = tail
        return self.lost - before
