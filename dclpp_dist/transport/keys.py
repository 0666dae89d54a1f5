"""Every Zenoh key expression of a run, built and parsed in this one module: `dclpp/<run_id>/...`.

    transitions/<actor_id>   actor -> learner, reliable stream of transition chunks
    weights                  learner -> actors, newest policy weights (broadcast)
    weights/latest           learner queryable: the newest weights for a late joiner
    control                  learner -> actors, pause/resume collection
    status/<role>/<id>       periodic status of every process (role `learner` or `actor`)
    alive/<role>/<id>[/<holder>]  liveliness tokens; an actor's carries its process's holder
                             (random, see `valid_holder`): two processes claiming one id differ

Example:
    >>> k = Keys("run1")
    >>> k.transitions(3), k.transitions_all()
    ('dclpp/run1/transitions/3', 'dclpp/run1/transitions/*')
    >>> k.parse_transitions("dclpp/run1/transitions/3")
    3
"""

from __future__ import annotations

from dataclasses import dataclass

ROOT = "dclpp"
ROLES = ("learner", "actor")
LEARNER_ID = 0
"""The learner's id in `status/learner/<id>` and `alive/learner/<id>` (there is one learner)."""
MAX_ID = 2**63 - 1
"""Largest id a key may carry: a longer digit string is refused before int() (which raises a
plain ValueError above 4300 digits, and would cost quadratic time below that)."""


HOLDER_MAX_LEN = 32


def valid_holder(holder: str) -> bool:
    """True for 1-32 ASCII lowercase letters or digits (one key chunk, no wildcard)."""
    return (
        isinstance(holder, str)
        and 0 < len(holder) <= HOLDER_MAX_LEN
        and holder.isascii()
        and all(ch.isdigit() or ch.islower() for ch in holder)
    )


class KeyFormatError(ValueError):
    """A run id, role, id or received key that does not follow the layout above."""


def valid_run_id(run_id: str) -> bool:
    """True for a non-empty run id of ASCII letters, digits, '-' and '_'."""
    return (
        isinstance(run_id, str)
        and bool(run_id)
        and run_id.isascii()
        and all(ch.isalnum() or ch in "-_" for ch in run_id)
    )


def _parse_id(text: str, key: str) -> int:
    # Canonical decimal only ("7", not "07" or "+7"), so that one process has one key.
    if (
        not (text.isascii() and text.isdigit())
        or (len(text) > 1 and text[0] == "0")
        or len(text) > len(str(MAX_ID))
        or int(text) > MAX_ID
    ):
        raise KeyFormatError(f"bad id {text[:40]!r} in key {key[:200]!r}")
    return int(text)


def _check_role_id(role: str, ident: int) -> None:
    if role not in ROLES:
        raise KeyFormatError(f"role must be one of {ROLES}, got {role!r}")
    if isinstance(ident, bool) or not isinstance(ident, int) or not 0 <= ident <= MAX_ID:
        raise KeyFormatError(f"id must be an integer in [0, 2^63), got {ident!r}")
    if role == "learner" and ident != LEARNER_ID:
        raise KeyFormatError(f"the learner's id is {LEARNER_ID}, got {ident!r}")


def matches(key_expr: str, key: str) -> bool:
    """Whether the concrete `key` is matched by `key_expr` (`*` = one chunk, `**` = any chunks)."""
    return _match(key_expr.split("/"), key.split("/"))


def _match(expr: list[str], chunks: list[str]) -> bool:
    if not expr:
        return not chunks
    head, rest = expr[0], expr[1:]
    if head == "**":
        return any(_match(rest, chunks[i:]) for i in range(len(chunks) + 1))
    if not chunks:
        return False
    return (head == "*" or head == chunks[0]) and _match(rest, chunks[1:])


@dataclass(frozen=True)
class Keys:
    """Key expressions of one run."""

    run_id: str

    def __post_init__(self) -> None:
        if not valid_run_id(self.run_id):
            raise KeyFormatError(
                f"run id must be non-empty letters, digits, '-' or '_', got {self.run_id!r}"
            )

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.run_id}"

    def transitions(self, actor_id: int) -> str:
        _check_role_id("actor", actor_id)
        return f"{self.prefix}/transitions/{actor_id}"

    def transitions_all(self) -> str:
        return f"{self.prefix}/transitions/*"

    def weights(self) -> str:
        return f"{self.prefix}/weights"

    def weights_latest(self) -> str:
        return f"{self.prefix}/weights/latest"

    def control(self) -> str:
        return f"{self.prefix}/control"

    def status(self, role: str, ident: int) -> str:
        _check_role_id(role, ident)
        return f"{self.prefix}/status/{role}/{ident}"

    def status_all(self) -> str:
        return f"{self.prefix}/status/**"

    def alive(self, role: str, ident: int, holder: str = "") -> str:
        """`holder` "": the bare `alive/<role>/<id>` (the learner's, serial mode's)."""
        _check_role_id(role, ident)
        if not holder:
            return f"{self.prefix}/alive/{role}/{ident}"
        if not valid_holder(holder):
            raise KeyFormatError(f"holder must be 1-32 lowercase letters or digits: {holder!r}")
        return f"{self.prefix}/alive/{role}/{ident}/{holder}"

    def alive_all(self) -> str:
        return f"{self.prefix}/alive/**"

    def learner_alive(self, epoch: int) -> str:
        """The learner's liveliness token, which carries its epoch: `alive/learner/0/<epoch>`."""
        if isinstance(epoch, bool) or not isinstance(epoch, int) or not 0 <= epoch <= MAX_ID:
            raise KeyFormatError(f"epoch must be an integer in [0, {MAX_ID}], got {epoch!r}")
        return f"{self.alive('learner', LEARNER_ID)}/{epoch}"

    def learner_alive_all(self) -> str:
        """Every learner token: `alive/learner/0` (no epoch) and `alive/learner/0/<epoch>`."""
        return f"{self.alive('learner', LEARNER_ID)}/**"

    def parse_learner_epoch(self, key: str) -> int | None:
        """The epoch of a learner token of this run, None for one without (an older build's);
        KeyFormatError for a key that is no learner token of this run."""
        base = self.alive("learner", LEARNER_ID)
        if key == base:
            return None
        if not key.startswith(base + "/"):
            raise KeyFormatError(f"not a learner token of run {self.run_id}: {key!r}")
        return _parse_id(key[len(base) + 1 :], key)

    def run_finished(self) -> str:
        """Queried by actors on every (re)connect: the learner answers once the run finished."""
        return f"{self.prefix}/run/finished"

    def parse_transitions(self, key: str) -> int:
        """The actor id of a `transitions/<actor_id>` key of this run, or KeyFormatError."""
        (ident,) = self._tail(key, "transitions", 1)
        return _parse_id(ident, key)

    def parse_status(self, key: str) -> tuple[str, int]:
        """(role, id) of a `status/<role>/<id>` key of this run, or KeyFormatError."""
        return self._role_id(key, "status")

    def parse_alive(self, key: str) -> tuple[str, int]:
        """(role, id) of an `alive/<role>/<id>[/<holder>]` key of this run, or KeyFormatError."""
        role, ident, _ = self.parse_alive_holder(key)
        return role, ident

    def parse_alive_holder(self, key: str) -> tuple[str, int, str]:
        """(role, id, holder) of an `alive/...` key of this run ("" for a bare one)."""
        if not (isinstance(key, str) and key.count("/") == self.prefix.count("/") + 4):
            return (*self._role_id(key, "alive"), "")
        bare, _, holder = key.rpartition("/")
        if not valid_holder(holder):
            raise KeyFormatError(f"bad holder {holder[:40]!r} in key {key[:200]!r}")
        return (*self._role_id(bare, "alive"), holder)

    def _role_id(self, key: str, channel: str) -> tuple[str, int]:
        role, ident_text = self._tail(key, channel, 2)
        ident = _parse_id(ident_text, key)
        try:
            _check_role_id(role, ident)
        except KeyFormatError as exc:
            raise KeyFormatError(f"{exc} in key {key!r}") from None
        return role, ident

    def _tail(self, key: str, channel: str, n: int) -> list[str]:
        if not isinstance(key, str):
            raise KeyFormatError(f"key must be a string, got {type(key).__name__}")
        head = f"{self.prefix}/{channel}/"
        parts = key[len(head) :].split("/") if key.startswith(head) else []
        if len(parts) != n or not all(parts):
            raise KeyFormatError(f"not a {channel} key of run {self.run_id!r}: {key[:200]!r}")
        return parts


# ---- deploy: one robot and its drive node --------------------------------------------------

DRIVE_PREFIX = "dclpp/robot"
"""Default key prefix of a robot's drive keys."""


def valid_prefix(prefix: str) -> bool:
    """True for '/'-separated chunks of ASCII letters, digits, '-' and '_' (no wildcards)."""
    return (
        isinstance(prefix, str) and bool(prefix) and all(valid_run_id(c) for c in prefix.split("/"))
    )


@dataclass(frozen=True)
class DriveKeys:
    """Key expressions between a robot and its drive node, under one prefix.

        <prefix>/scan      robot -> node, every scan
        <prefix>/odom      robot -> node, odometry (before the scan it goes with)
        <prefix>/goal      anyone -> node, the goal
        <prefix>/cmd_vel   node -> robot, one command per scan, zeros on a safety stop
        <prefix>/status    node -> anyone, JSON state, counters, on change and each second

    >>> DriveKeys().scan, DriveKeys("lab/r2").inputs()
    ('dclpp/robot/scan', 'lab/r2/*')
    """

    prefix: str = DRIVE_PREFIX

    def __post_init__(self) -> None:
        if not valid_prefix(self.prefix):
            raise KeyFormatError(
                f"prefix must be '/'-separated letters, digits, '-' or '_', got {self.prefix!r}"
            )

    @property
    def scan(self) -> str:
        return f"{self.prefix}/scan"

    @property
    def odom(self) -> str:
        return f"{self.prefix}/odom"

    @property
    def goal(self) -> str:
        return f"{self.prefix}/goal"

    @property
    def cmd_vel(self) -> str:
        return f"{self.prefix}/cmd_vel"

    @property
    def status(self) -> str:
        return f"{self.prefix}/status"

    def inputs(self) -> str:
        """One expression for scan, odom and goal, so that one FIFO keeps their order."""
        return f"{self.prefix}/*"
