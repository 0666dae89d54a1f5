"""An actor whose endpoint does not answer says so, with the endpoint, and stops on a signal."""

from __future__ import annotations

import logging
import time

from dclpp_dist.config import Config
from dclpp_dist.runtime.processes import Endpoints, open_client_until_reached
from dclpp_dist.transport.zenoh_bus import ZenohBus


def test_an_unreachable_endpoint_is_named_at_once_and_then_at_a_bounded_rate(free_port, caplog):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    started = time.monotonic()

    def stop() -> bool:
        return time.monotonic() - started > 1.5

    with caplog.at_level(logging.WARNING, logger="dclpp.process"):
        bus = open_client_until_reached(
            Endpoints(connect=(endpoint,)), Config(), stop, "actor", try_ms=200, notice_every_s=0.5
        )
    elapsed_s = time.monotonic() - started
    assert bus is None, "a stop during the wait must end it"
    said = [r.getMessage() for r in caplog.records if "cannot reach" in r.getMessage()]
    assert said and all(endpoint in m and "nothing listens there yet" in m for m in said), said
    # Tries of 0.2 s for 1.5 s, at most one notice per 0.5 s (and one at once).
    assert 2 <= len(said) <= 1 + elapsed_s / 0.5, (elapsed_s, said)
    assert "user/password" not in said[0], "no Zenoh config, so no credentials to blame"


def test_a_reachable_endpoint_gives_a_connected_client(free_port):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    peer = ZenohBus.open("peer", listen=[endpoint])
    try:
        bus = open_client_until_reached(
            Endpoints(connect=(endpoint,)), Config(), lambda: False, "actor", try_ms=2000
        )
        assert bus is not None
        bus.close()
    finally:
        peer.close()
