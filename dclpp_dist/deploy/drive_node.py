"""The drive node's process shell: a `DriveCore` behind a `Bus` (Zenoh in production).

One FIFO subscription on `<prefix>/*` keeps scan, odometry and goal in their publication order
(odometry published before a scan is handled before it). Each round drains what arrived and
answers only the newest well-formed scan of the round (older ones are counted in
`scans_skipped`), with the odometry that arrived before it: a slow round never builds a queue
of stale commands. Commands go reliably on `cmd_vel`; the status
goes newest-wins on `status`, on every change of state and each `status_every_s`.

    node = DriveNode(bus, core, DriveKeys("dclpp/robot"))
    while not stop():
        node.poll(timeout_s=0.01)
    node.close()       # publishes a final zero command
"""

from __future__ import annotations

import time

from dclpp_dist.deploy.drive import DriveCore
from dclpp_dist.transport.drive_messages import Command, encode_command, encode_drive_status
from dclpp_dist.transport.keys import DriveKeys

INPUT_CAPACITY = 256


class DriveNode:
    """Feeds bus frames to a `DriveCore` and publishes its commands and status."""

    def __init__(
        self,
        bus,
        core: DriveCore,
        keys: DriveKeys,
        *,
        status_every_s: float = 1.0,
        clock=time.monotonic,
    ) -> None:
        self.bus, self.core, self.keys = bus, core, keys
        self.clock = clock
        self.status_every_s = status_every_s
        self._channels = {keys.scan: "scan", keys.odom: "odom", keys.goal: "goal"}
        self._inputs = bus.subscribe(keys.inputs(), capacity=INPUT_CAPACITY)
        self._status_due = 0.0
        self._last_state: tuple | None = None

    def poll(self, timeout_s: float = 0.01) -> int:
        """One round: wait up to `timeout_s` for a frame, handle all that arrived; returns the
        number of commands published."""
        first = self._inputs.recv(timeout_s)
        batch = []
        while first is not None:
            batch.append((first, self.clock()))
            first = self._inputs.try_recv()
        decoded = []
        for (key, payload), arrived in batch:
            channel = self._channels.get(key)
            if channel is None:
                continue  # our own cmd_vel / status, or another node's keys under the prefix
            message = self.core.decode(channel, payload, arrived)
            if message is not None:
                decoded.append((channel, message, arrived))
        last_scan = max(
            (i for i, (channel, _, _) in enumerate(decoded) if channel == "scan"), default=-1
        )
        published = 0
        for i, (channel, message, arrived) in enumerate(decoded):
            if channel == "scan" and i != last_scan:
                self.core.scans_skipped += 1
                continue
            cmd = self.core.handle(channel, message, arrived)
            if cmd is not None:
                self._publish(cmd)
                self.core.record_compute(self.clock() - arrived)
                published += 1
        now = self.clock()
        cmd = self.core.tick(now)
        if cmd is not None:
            self._publish(cmd)
            published += 1
        self._maybe_status(now)
        return published

    def close(self) -> None:
        """Publish a zero command and a last status."""
        now = self.clock()
        self._publish(self.core.shutdown(now))
        self.bus.put_latest(self.keys.status, encode_drive_status(self.core.status(now)))

    def _publish(self, cmd: Command) -> None:
        self.bus.put(self.keys.cmd_vel, encode_command(cmd))

    def _maybe_status(self, now: float) -> None:
        state = (self.core.state, self.core.reason)
        if state == self._last_state and now < self._status_due:
            return
        self._last_state = state
        self._status_due = now + self.status_every_s
        self.bus.put_latest(self.keys.status, encode_drive_status(self.core.status(now)))


def drive_main(
    policy_path: str,
    connect: list[str],
    prefix: str,
    settings,
    zenoh_config: str | None = None,
    max_seconds: float | None = None,
) -> int:
    """The `dclpp-dist drive` process: open a Zenoh client, run the node until a signal."""
    from dclpp_dist.deploy.onnx_policy import OnnxPolicy
    from dclpp_dist.runtime.processes import StopFlag
    from dclpp_dist.transport.zenoh_bus import ZenohBus

    policy = OnnxPolicy.load(policy_path)
    keys = DriveKeys(prefix)
    stop = StopFlag().install()
    bus = ZenohBus.open("client", connect=connect, config_file=zenoh_config)
    try:
        node = DriveNode(bus, DriveCore(policy, settings), keys)
        deadline = None if max_seconds is None else time.monotonic() + max_seconds
        while not stop() and (deadline is None or time.monotonic() < deadline):
            node.poll(timeout_s=0.01)
        node.close()
        time.sleep(0.2)  # let the last command leave before the session closes
    finally:
        bus.close()
    return 0
