"""Two "hosts" on one machine for tests: network namespaces joined by a veth pair (needs root).

Not a test module; import it as `from tests import netns`. Each `two_hosts()` gets unique
namespace and device names and a random /30 in 10.231.0.0/16, used only inside the two
namespaces it creates, and deletes everything on the way out, even when the test fails.
Processes go in with `exec_argv`; `cut()`/`heal()` make and mend a partition; processes still
inside when the block ends are killed (they can only be this test's own).

Example (a learner and an actor on two hosts, partitioned for 10 s):
    >>> from tests import netns
    >>> ok, why = netns.netns_available()
    >>> if not ok: pytest.skip(why)
    >>> with netns.two_hosts() as hosts:
    ...     ep = hosts.endpoint(7447)                       # 'tcp/10.231.x.y:7447'
    ...     learner = subprocess.Popen(hosts.exec_argv(hosts.learner_ns,
    ...         ["dclpp-dist", "learner", "--listen", ep, ...]))
    ...     actor = subprocess.Popen(hosts.exec_argv(hosts.actor_ns,
    ...         ["dclpp-dist", "actor", "--connect", ep, ...]))
    ...     hosts.cut(); time.sleep(10); hosts.heal()
    ...     ...  # stop learner and actor here; leftovers are killed on exit

Partition kinds (`cut(how=...)`):
    "drop"  (default) a blackhole qdisc on both ends: every packet is silently lost while both
            interfaces stay up, like a failed switch or a routing black hole. TCP sees only
            missing ACKs, so only timeouts (Zenoh's lease, TCP retransmission) notice it.
    "down"  the learner's end is set administratively down (the actor's end loses carrier),
            like a pulled cable at the learner.
There is no `ping` binary, no netem and no iptables/nft here: probe with `can_connect`.
"""

from __future__ import annotations

import contextlib
import functools
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

SUBNET = "10.231"
"""First two octets of every address; each run picks a random /30 inside."""
_IP_TIMEOUT_S = 10.0
_counter = 0


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    result = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=_IP_TIMEOUT_S)
    if check and result.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {result.stderr.strip()}")
    return result


def _tc(ns: str, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    result = subprocess.run(
        ["tc", "-n", ns, *args], capture_output=True, text=True, timeout=_IP_TIMEOUT_S
    )
    if check and result.returncode != 0:
        raise RuntimeError(f"tc -n {ns} {' '.join(args)}: {result.stderr.strip()}")
    return result


@functools.lru_cache(maxsize=1)
def netns_available() -> tuple[bool, str]:
    """(True, "") when this process may create namespaces and veth pairs, else (False, why)."""
    if sys.platform != "linux":
        return False, f"network namespaces need Linux (this is {sys.platform})"
    if os.geteuid() != 0:
        return False, "network namespaces need root (ip netns add)"
    for tool in ("ip", "tc"):
        if shutil.which(tool) is None:
            return False, f"no `{tool}` binary (iproute2 is not installed)"
    probe = f"dclpp_probe_{os.getpid()}_{secrets.token_hex(3)}"
    result = _ip("netns", "add", probe, check=False)
    if result.returncode != 0:
        return False, f"`ip netns add` is refused here: {result.stderr.strip()}"
    try:
        dev = f"dcp{secrets.token_hex(3)}"
        made = _ip(
            "-n", probe, "link", "add", dev, "type", "veth", "peer", "name", dev + "b", check=False
        )
        if made.returncode != 0:
            return False, f"veth pairs are refused here: {made.stderr.strip()}"
        qdisc = _tc(probe, "qdisc", "add", "dev", dev, "root", "blackhole", check=False)
        if qdisc.returncode != 0:
            return False, f"the blackhole qdisc is refused here: {qdisc.stderr.strip()}"
    finally:
        _ip("netns", "del", probe, check=False)  # takes the veth pair with it
    return True, ""


@dataclass
class TwoHosts:
    """Two namespaces joined by a veth pair: `learner_ip` in `learner_ns`, `actor_ip` in
    `actor_ns`, on one /30 and nothing else (no route out, no DNS)."""

    learner_ns: str
    actor_ns: str
    learner_ip: str
    actor_ip: str
    learner_dev: str
    actor_dev: str
    cut_how: str | None = field(default=None)

    def exec_argv(self, ns: str, argv: Sequence[str]) -> list[str]:
        """`argv` run inside namespace `ns` (for subprocess.Popen/run)."""
        if ns not in (self.learner_ns, self.actor_ns):
            raise ValueError(f"{ns!r} is not one of this pair's namespaces")
        return ["ip", "netns", "exec", ns, *argv]

    def endpoint(self, port: int, proto: str = "tcp") -> str:
        """A Zenoh endpoint on the learner's address, e.g. 'tcp/10.231.7.1:7447'."""
        return f"{proto}/{self.learner_ip}:{port}"

    @property
    def is_cut(self) -> bool:
        return self.cut_how is not None

    def cut(self, how: str = "drop") -> None:
        """Partition the two hosts (see the module docstring for `how`); idempotent."""
        if how not in ("drop", "down"):
            raise ValueError(f"how must be 'drop' or 'down', got {how!r}")
        if self.cut_how == how:
            return
        self.heal()
        if how == "drop":
            for ns, dev in ((self.learner_ns, self.learner_dev), (self.actor_ns, self.actor_dev)):
                _tc(ns, "qdisc", "add", "dev", dev, "root", "blackhole")
        else:
            _ip("-n", self.learner_ns, "link", "set", self.learner_dev, "down")
        self.cut_how = how

    def heal(self) -> None:
        """Undo `cut()`; idempotent."""
        if self.cut_how == "drop":
            for ns, dev in ((self.learner_ns, self.learner_dev), (self.actor_ns, self.actor_dev)):
                _tc(ns, "qdisc", "del", "dev", dev, "root", check=False)
        elif self.cut_how == "down":
            _ip("-n", self.learner_ns, "link", "set", self.learner_dev, "up")
        self.cut_how = None

    def can_connect(self, from_ns: str, ip: str, port: int, timeout_s: float = 1.0) -> bool:
        """Whether a TCP connect from `from_ns` to ip:port succeeds within `timeout_s`."""
        code = (
            "import socket, sys\n"
            f"s = socket.create_connection(({ip!r}, {int(port)}), timeout={timeout_s})\n"
            "s.close()\n"
        )
        try:
            result = subprocess.run(
                self.exec_argv(from_ns, [sys.executable, "-c", code]),
                capture_output=True,
                timeout=timeout_s + 10,
            )
        except subprocess.TimeoutExpired:
            return False
        return result.returncode == 0

    def pids(self) -> list[int]:
        """Processes still running in either namespace."""
        found = []
        for ns in (self.learner_ns, self.actor_ns):
            result = _ip("netns", "pids", ns, check=False)
            found += [int(p) for p in result.stdout.split() if p.isdigit()]
        return found


def _kill_leftovers(hosts: TwoHosts) -> None:
    # Only processes inside this run's own namespaces: the test started every one of them.
    for pid in hosts.pids():
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)
    deadline = time.monotonic() + 5.0
    while hosts.pids() and time.monotonic() < deadline:
        time.sleep(0.05)


@contextlib.contextmanager
def two_hosts() -> Iterator[TwoHosts]:
    """A fresh `TwoHosts`, torn down on exit: leftover processes inside killed, namespaces
    (and with them the veth pair) deleted."""
    global _counter
    _counter += 1
    token = secrets.token_hex(3)  # device names are at most 15 characters
    tag = f"{os.getpid()}_{_counter}_{token}"  # unique even beside a crashed run's leftovers
    third, block = secrets.randbelow(256), secrets.randbelow(64)
    hosts = TwoHosts(
        learner_ns=f"dclpp_{tag}_l",
        actor_ns=f"dclpp_{tag}_a",
        learner_ip=f"{SUBNET}.{third}.{4 * block + 1}",
        actor_ip=f"{SUBNET}.{third}.{4 * block + 2}",
        learner_dev=f"dcl{token}l",
        actor_dev=f"dcl{token}a",
    )
    made: list[str] = []
    try:
        for ns in (hosts.learner_ns, hosts.actor_ns):
            _ip("netns", "add", ns)
            made.append(ns)
        # Created inside the learner namespace, so no device ever appears in the host's own.
        _ip(
            "-n",
            hosts.learner_ns,
            "link",
            "add",
            hosts.learner_dev,
            "type",
            "veth",
            "peer",
            "name",
            hosts.actor_dev,
            "netns",
            hosts.actor_ns,
        )
        for ns, dev, ip in (
            (hosts.learner_ns, hosts.learner_dev, hosts.learner_ip),
            (hosts.actor_ns, hosts.actor_dev, hosts.actor_ip),
        ):
            _ip("-n", ns, "addr", "add", f"{ip}/30", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield hosts
    finally:
        try:
            hosts.heal()
            _kill_leftovers(hosts)
        finally:
            for ns in reversed(made):
                _ip("netns", "del", ns, check=False)
