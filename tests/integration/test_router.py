"""`dclpp-dist router` for real: two clients that only know the router reach each other."""

from __future__ import annotations

import signal
import time

from dclpp_dist.transport.zenoh_bus import ZenohBus
from tests.runtime_helpers import kill_group, spawn_cli
from tests.unit.test_bad_input import run_cli


def test_clients_talk_through_the_router(tmp_path, free_port):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = spawn_cli(["router", "--listen", endpoint], tmp_path / "router.log")
    a = b = None
    try:
        a = ZenohBus.open("client", connect=[endpoint], connect_timeout_ms=60_000)
        b = ZenohBus.open("client", connect=[endpoint], connect_timeout_ms=60_000)
        sub = b.subscribe("dclpp/t/ping/*", capacity=16)
        got = None
        deadline = time.monotonic() + 60
        while got is None and time.monotonic() < deadline:
            a.put("dclpp/t/ping/0", b"hello")  # repeated: the subscription may still propagate
            got = sub.recv(timeout_s=0.5)
        assert got == ("dclpp/t/ping/0", b"hello"), (tmp_path / "router.log").read_text()
        assert router.poll() is None
        router.send_signal(signal.SIGTERM)
        assert router.wait(timeout=60) == 0
    finally:
        for bus in (a, b):
            if bus is not None:
                bus.close()
        kill_group(router)
    log = (tmp_path / "router.log").read_text()
    assert f"router listening on {endpoint}" in log and "stopped by SIGTERM" in log


def test_a_busy_or_bad_endpoint_is_one_line_and_exit_2(free_port):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        for argv in (["router", "--listen", busy], ["router", "--listen", "bogus"], ["router"]):
            r = run_cli(argv)
            assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, (argv, r.stderr)
            assert "Traceback" not in r.stderr
