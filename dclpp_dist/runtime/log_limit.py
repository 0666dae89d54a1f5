"""`WarnEvery`: at most one log line per topic per period, saying how many were left out.

A flood of rejected frames must not become a flood of log lines on the training thread (the
counters still count each one).

Example:
    >>> warn = WarnEvery(log, every_s=10.0)
    >>> warn("bad_tag", "rejected message on %s: %s", key, "bad_tag")  # logged
    >>> warn("bad_tag", "rejected message on %s: %s", key, "bad_tag")  # counted, not logged
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

WARN_EVERY_S = 10.0
"""Default period of one topic's lines [s]."""


class WarnEvery:
    """Logs a topic's first warning, then at most one per `every_s`, with the count left out."""

    def __init__(
        self,
        log: logging.Logger,
        every_s: float = WARN_EVERY_S,
        clock: Callable[[], float] = time.monotonic,
    ):
        self._log, self.every_s, self._clock = log, every_s, clock
        self._last: dict[str, float] = {}
        self._left_out: dict[str, int] = {}

    def __call__(self, topic: str, msg: str, *args) -> bool:
        """Log `msg % args` unless `topic` was logged less than `every_s` ago; True if logged."""
        now = self._clock()
        last = self._last.get(topic)
        if last is not None and now - last < self.every_s:
            self._left_out[topic] = self._left_out.get(topic, 0) + 1
            return False
        left_out = self._left_out.pop(topic, 0)
        if left_out and last is not None:
            msg += " (and %d more like it in the last %.0f s)"
            args = (*args, left_out, now - last)
        self._last[topic] = now
        self._log.warning(msg, *args)
        return True
