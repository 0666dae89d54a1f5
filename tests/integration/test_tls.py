"""TLS (and mutual TLS) through `--zenoh-config` files, with a throwaway CA made by `openssl`.

Zenoh 1.10 keys used (transport/link/tls/...): a listener needs `listen_private_key` and
`listen_certificate`; a connecting client trusts `root_ca_certificate` (without it, only the
public web roots). Mutual TLS needs `enable_mtls: true` on BOTH sides: the listener then checks
client certificates against its `root_ca_certificate`, and the client sends
`connect_certificate` / `connect_private_key` only when its own `enable_mtls` is true (without
it the listener logs "peer sent no certificates" and the client times out).
"""

import json
import shutil
import subprocess
import sys
import threading

import pytest

from dclpp_dist.runtime.status import StatusPublisherState, encode_status
from dclpp_dist.transport.bus import BusError
from dclpp_dist.transport.keys import Keys
from dclpp_dist.transport.zenoh_bus import ZenohBus
from tests.runtime_helpers import wait_until

K = Keys("tlstest")

pytestmark = pytest.mark.skipif(
    shutil.which("openssl") is None,
    reason="openssl is not installed: cannot make test certificates",
)


def openssl(*args, cwd):
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    """A CA and two leaf certificates (server, client) for 127.0.0.1/localhost, valid one day."""
    d = tmp_path_factory.mktemp("pki")
    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes")
    openssl(
        "req",
        "-x509",
        "-new",
        *ec,
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "1",
        "-subj",
        "/CN=dclpp-test-ca",
        "-addext",
        "basicConstraints=critical,CA:TRUE",
        "-addext",
        "keyUsage=critical,keyCertSign,cRLSign",
        cwd=d,
    )
    (d / "leaf.ext").write_text(
        "subjectAltName=IP:127.0.0.1,DNS:localhost\n"
        "basicConstraints=critical,CA:FALSE\n"
        "keyUsage=critical,digitalSignature\n"
        "extendedKeyUsage=serverAuth,clientAuth\n"
    )
    for n, name in enumerate(("server", "client"), start=1):
        openssl(
            "req",
            "-new",
            *ec,
            "-keyout",
            f"{name}.key",
            "-out",
            f"{name}.csr",
            "-subj",
            f"/CN=dclpp-test-{name}",
            cwd=d,
        )
        openssl(
            "x509",
            "-req",
            "-in",
            f"{name}.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-set_serial",
            str(n),
            "-days",
            "1",
            "-extfile",
            "leaf.ext",
            "-out",
            f"{name}.pem",
            cwd=d,
        )
    return d


def write_json5(path, obj, comment):
    path.write_text(f"// {comment}\n{json.dumps(obj, indent=2)}\n")
    return str(path)


def peer_config(pki, port, mtls=False):
    tls = {
        "listen_private_key": str(pki / "server.key"),
        "listen_certificate": str(pki / "server.pem"),
    }
    if mtls:
        tls.update(enable_mtls=True, root_ca_certificate=str(pki / "ca.pem"))
    return write_json5(
        pki / f"peer_{port}.json5",
        {
            "listen": {"endpoints": [f"tls/127.0.0.1:{port}"]},
            "transport": {"link": {"protocols": ["tls"], "tls": tls}},
        },
        "the learner: accepts TLS only",
    )


def client_config(pki, port, trust=True, mtls=False, name="client"):
    tls = {"root_ca_certificate": str(pki / "ca.pem")} if trust else {}
    if mtls:
        tls.update(
            enable_mtls=True,
            connect_private_key=str(pki / "client.key"),
            connect_certificate=str(pki / "client.pem"),
        )
    return write_json5(
        pki / f"{name}_{port}.json5",
        {
            "connect": {"endpoints": [f"tls/127.0.0.1:{port}"]},
            "transport": {"link": {"tls": tls}},
        },
        "an actor or `status`",
    )


@pytest.fixture
def buses():
    opened = []
    yield opened
    for bus in reversed(opened):
        bus.close()


def check_round_trip_and_liveliness(peer, client):
    sub = peer.subscribe(K.transitions_all(), capacity=16)
    back = client.subscribe(K.weights(), capacity=16)
    assert wait_until(lambda: client.has_subscribers(K.transitions(0)), 5)
    client.put(K.transitions(0), b"chunk over tls")
    assert sub.recv(timeout_s=5) == (K.transitions(0), b"chunk over tls")
    assert wait_until(lambda: peer.has_subscribers(K.weights()), 5)
    peer.put(K.weights(), b"weights over tls")
    assert back.recv(timeout_s=5) == (K.weights(), b"weights over tls")
    watcher = peer.watch_alive(K.alive_all())
    token = client.declare_alive(K.alive("actor", 0))
    assert wait_until(lambda: watcher.alive() == {K.alive("actor", 0)}, 5)
    token.close()
    assert wait_until(lambda: watcher.alive() == set(), 5)


def test_tls_round_trip_and_liveliness(pki, free_port, buses):
    port = free_port()
    buses.append(ZenohBus.open("peer", config_file=peer_config(pki, port)))
    buses.append(
        ZenohBus.open("client", config_file=client_config(pki, port), connect_timeout_ms=5000)
    )
    check_round_trip_and_liveliness(*buses)


def test_client_that_does_not_trust_the_ca_is_refused(pki, free_port, buses):
    port = free_port()
    buses.append(ZenohBus.open("peer", config_file=peer_config(pki, port)))
    with pytest.raises(BusError, match="Unable to connect"):
        buses.append(
            ZenohBus.open(
                "client", config_file=client_config(pki, port, trust=False), connect_timeout_ms=1500
            )
        )


def test_plain_tcp_is_not_accepted_on_the_tls_port(pki, free_port, buses):
    port = free_port()
    buses.append(ZenohBus.open("peer", config_file=peer_config(pki, port)))
    with pytest.raises(BusError, match="Unable to connect"):
        buses.append(
            ZenohBus.open("client", connect=[f"tcp/127.0.0.1:{port}"], connect_timeout_ms=1500)
        )


def test_mutual_tls_round_trip_and_a_client_without_certificate_is_refused(pki, free_port, buses):
    port = free_port()
    buses.append(ZenohBus.open("peer", config_file=peer_config(pki, port, mtls=True)))
    with pytest.raises(BusError, match="Unable to connect"):
        ZenohBus.open(
            "client", config_file=client_config(pki, port, name="nocert"), connect_timeout_ms=1500
        )
    buses.append(
        ZenohBus.open(
            "client", config_file=client_config(pki, port, mtls=True), connect_timeout_ms=5000
        )
    )
    check_round_trip_and_liveliness(*buses)


def test_status_command_connects_with_the_config_files_endpoint(pki, free_port, buses):
    port = free_port()
    peer = ZenohBus.open("peer", config_file=peer_config(pki, port, mtls=True))
    buses.append(peer)
    state = StatusPublisherState(K.run_id, "learner", 0)
    fields = dict(
        updates=1,
        updates_per_s=1.0,
        env_steps=2,
        transitions_per_s=3.0,
        replay_size=2,
        policy_version=1,
        actors_alive=0,
        transitions_lost=0,
        messages_rejected=0,
        utd_ratio=0.5,
        policy_lag_mean=0.0,
    )
    stop = threading.Event()

    def publish():
        for _ in range(300):
            if stop.wait(0.1):
                return
            peer.put_latest(K.status("learner", 0), encode_status(state.message(**fields)))

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "dclpp_dist",
                "status",
                "--once",
                "--json",
                "--run-id",
                K.run_id,
                "--zenoh-config",
                client_config(pki, port, mtls=True),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        stop.set()
        thread.join(timeout=5)
    assert r.returncode == 0, r.stderr
    (line,) = r.stdout.splitlines()
    assert json.loads(line)["role"] == "learner"
