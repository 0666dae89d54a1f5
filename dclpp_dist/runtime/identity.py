"""Actor identity in a run: ids drawn collision-free, explicit ids refused when already held,
claims decided after the claimant's own token is declared, and a fresh task stream for every
actor process.

    claim = claim_actor_id(bus, keys, wanted=None, holder=new_holder())   # or wanted=5
    actor_id, token = claim.actor_id, claim.token                          # IdTaken: exit 2

A claim declares `alive/actor/<id>/<holder>` and only then looks for a second holder of the id
(two processes started at one instant both pass any check made before declaring). The rule,
`keeps_id`: a holder seen before declaring wins; among holders that declared together, within
`SETTLE_S` of one another, the smallest holder string wins. A supervisor's restart names its
predecessor's holder: that one token is waited out (a killed process's token can outlive it by
Zenoh's 10 s lease), any other holder of the id is a refusal.
"""

from __future__ import annotations

import logging
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

AUTO_ID_LOW = 1_000_000
"""Drawn ids lie in [AUTO_ID_LOW, AUTO_ID_HIGH): explicit --actor-id-base ranges stay below."""
AUTO_ID_HIGH = 2**53
"""Exact in every JSON reader (a double's integer range)."""
EXIT_ID_TAKEN = 2
"""Exit code of an actor process whose explicit id is already held in the run."""
SETTLE_S = 0.5
"""Wait after declaring [s] before looking for a second holder: longer than twice a token's
trip through the router (ms on a LAN), so that of two claims either both see each other or the
later one saw the earlier before declaring."""
PREDECESSOR_WAIT_S = 15.0
"""How long a restarted actor waits for its predecessor's token to go [s]: Zenoh's 10 s lease
plus a margin."""
POLL_S = 0.1
DRAW_TRIES = 8

log = logging.getLogger("dclpp.identity")


class RandomInts(Protocol):
    def randrange(self, start: int, stop: int) -> int: ...


class IdTaken(Exception):
    """The explicit id is held by another process of the run."""


@dataclass
class Claim:
    actor_id: int
    holder: str
    token: Any
    """The declared liveliness token: closing it gives the id up."""


def draw_actor_id(taken: set[int], rng: RandomInts) -> int:
    """An id in [AUTO_ID_LOW, AUTO_ID_HIGH) not in `taken` (ids alive in the run now).

    Two actors drawing at the same moment collide with probability ~1e-16 per pair.
    """
    while True:
        candidate = rng.randrange(AUTO_ID_LOW, AUTO_ID_HIGH)
        if candidate not in taken:
            return candidate


def new_task_stream() -> int:
    """A random task-stream id > 0 for one actor process (0 is serial mode's stream)."""
    return secrets.randbits(62) + 1


def new_holder() -> str:
    """A random holder for one actor process's liveliness token (16 hex digits)."""
    return secrets.token_hex(8)


def actor_holders(alive_keys, keys) -> dict[int, set[str]]:
    """Holders of each actor id among liveliness keys ("" for a bare `alive/actor/<id>`)."""
    from dclpp_dist.transport.keys import KeyFormatError

    held: dict[int, set[str]] = {}
    for key in alive_keys:
        try:
            role, ident, holder = keys.parse_alive_holder(key)
        except KeyFormatError:
            continue
        if role == "actor":
            held.setdefault(ident, set()).add(holder)
    return held


def keeps_id(holder: str, before: set[str], after: set[str]) -> bool:
    """Whether `holder` keeps its id: nobody held it before it declared (`before`), and none of
    the holders seen `SETTLE_S` after (`after`) sorts before it."""
    if before - {holder}:
        return False
    return all(holder < other for other in after - {holder})


def alive_actor_ids(bus, keys) -> set[int]:
    """Ids whose liveliness token is declared in the run now (the learner must be reachable)."""
    watcher = bus.watch_alive(keys.alive_all())
    try:
        return set(actor_holders(watcher.alive(), keys))
    finally:
        watcher.close()


def claim_actor_id(
    bus,
    keys,
    wanted: int | None,
    holder: str,
    *,
    predecessor: str | None = None,
    rng: RandomInts | None = None,
    stop: Callable[[], bool] = lambda: False,
    settle_s: float = SETTLE_S,
    predecessor_wait_s: float = PREDECESSOR_WAIT_S,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> Claim | None:
    """Declare `holder`'s token for `wanted` (None: a drawn id) and keep it if `keeps_id`.

    A drawn id that loses is drawn again; an explicit one raises IdTaken. `predecessor`: the
    holder this process restarts, waited out for up to `predecessor_wait_s`. None if `stop()`
    came first.
    """
    import random

    rng = rng or random.SystemRandom()
    watcher = bus.watch_alive(keys.alive_all())
    lost: set[int] = set()
    try:
        for _ in range(DRAW_TRIES):
            held = actor_holders(watcher.alive(), keys)
            if wanted is None:
                actor_id = draw_actor_id(set(held) | lost, rng)
            else:
                actor_id = wanted
                deadline = clock() + predecessor_wait_s
                if predecessor in held.get(actor_id, ()):
                    log.info(
                        "actor %d: waiting up to %.0f s for the token of the process it "
                        "restarts to go",
                        actor_id,
                        predecessor_wait_s,
                    )
                while predecessor in held.get(actor_id, ()) and clock() < deadline:
                    if stop():
                        return None
                    sleep(POLL_S)
                    held = actor_holders(watcher.alive(), keys)
            before = held.get(actor_id, set())
            if before and wanted is not None:
                raise IdTaken(actor_id)
            if before:
                lost.add(actor_id)
                continue
            token = bus.declare_alive(keys.alive("actor", actor_id, holder))
            sleep(settle_s)
            after = actor_holders(watcher.alive(), keys).get(actor_id, set())
            if keeps_id(holder, before, after):
                return Claim(actor_id, holder, token)
            token.close()
            if wanted is not None:
                raise IdTaken(actor_id)
            lost.add(actor_id)
        raise RuntimeError(f"no free actor id after {DRAW_TRIES} draws")
    finally:
        watcher.close()
