"""Zenoh access control (configs/zenoh/, issue 26 item 4): through `dclpp-dist router` running the
shipped ACL, only the learner's user can publish weights, control, the learner's status and the
learner's liveliness; an actor host's user is dropped by the router, and nobody else gets in.

The shipped files are used as shipped, except the two things a user must fill in: the path of
the router's user dictionary and the passwords (CHANGE-ME)."""

from __future__ import annotations

import json
import secrets
import time
from dataclasses import dataclass, replace
from pathlib import Path

import pytest

from dclpp_dist.transport.bus import BusError
from dclpp_dist.transport.keys import Keys
from dclpp_dist.transport.messages import (
    Control,
    Weights,
    decode_weights,
    encode_control,
    encode_weights,
)
from dclpp_dist.transport.zenoh_bus import PLACEHOLDER_PASSWORD, ZenohBus, make_config
from tests.conftest import _free_port
from tests.integration.test_forged_weights import FORGED_VERSION, actor_has_weights
from tests.runtime_helpers import (
    SMALL_MODEL,
    TINY,
    StatusWatcher,
    kill_group,
    spawn_cli,
    wait_until,
)

pytestmark = pytest.mark.slow

SHIPPED = Path(__file__).resolve().parents[2] / "configs" / "zenoh"
SHIPPED_DICTIONARY = "/etc/dclpp/zenoh-users.txt"
RUN_ID = "acl"
K = Keys(RUN_ID)


@dataclass
class Deployment:
    endpoint: str
    learner_config: str
    actor_config: str
    wrong_password_config: str
    router_log: Path


def fill_in(text: str, placeholder: str, value: str) -> str:
    assert text.count(placeholder) == 1, f"the shipped file should name {placeholder!r} once"
    return text.replace(placeholder, value)


@pytest.fixture
def deployment(tmp_path):
    """The shipped router, its dictionary and the two users' files, filled in, and the router
    started as a user would (`dclpp-dist router --zenoh-config`)."""
    passwords = {"dclpp-learner": secrets.token_hex(16), "dclpp-actor": secrets.token_hex(16)}
    dictionary = tmp_path / "zenoh-users.txt"
    dictionary.write_text("".join(f"{u}:{p}\n" for u, p in passwords.items()))
    dictionary.chmod(0o600)
    router_config = tmp_path / "router-acl.json5"
    router_config.write_text(
        fill_in(
            (SHIPPED / "router-acl.json5").read_text(),
            f'dictionary_file: "{SHIPPED_DICTIONARY}"',
            f'dictionary_file: "{dictionary}"',
        )
    )
    files = {}
    for name, user, password in (
        ("learner", "dclpp-learner", passwords["dclpp-learner"]),
        ("actor", "dclpp-actor", passwords["dclpp-actor"]),
        ("wrong", "dclpp-actor", "not-" + passwords["dclpp-actor"]),
    ):
        shipped = (SHIPPED / f"{'learner' if name == 'learner' else 'actor'}.json5").read_text()
        assert f'user: "{user}"' in shipped
        files[name] = tmp_path / f"{name}.json5"
        filled = fill_in(shipped, f'password: "{PLACEHOLDER_PASSWORD}"', f'password: "{password}"')
        files[name].write_text(filled)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    log = tmp_path / "router.log"
    router = spawn_cli(["router", "--listen", endpoint, "--zenoh-config", str(router_config)], log)
    try:
        assert wait_until(lambda: "router listening" in log.read_text(), 60), log.read_text()
        yield Deployment(
            endpoint, str(files["learner"]), str(files["actor"]), str(files["wrong"]), log
        )
    finally:
        kill_group(router)
    assert "Traceback" not in log.read_text(), log.read_text()


@pytest.fixture
def buses():
    opened: list[ZenohBus] = []
    yield opened
    for bus in reversed(opened):
        bus.close()


def client(d: Deployment, config: str | None, buses: list, mode: str = "client") -> ZenohBus:
    bus = ZenohBus.open(mode, connect=[d.endpoint], config_file=config, connect_timeout_ms=10_000)
    buses.append(bus)
    return bus


def drain(sub) -> list[tuple[str, bytes]]:
    got = []
    while (item := sub.try_recv()) is not None:
        got.append(item)
    return got


def test_only_the_learners_user_publishes_weights_control_its_status_and_liveliness(
    deployment, buses
):
    d = deployment
    observer = client(d, d.actor_config, buses)
    obeyed = [K.weights(), K.control(), K.status("learner", 0)]
    subs = {key: observer.subscribe(key, capacity=16) for key in obeyed}
    transitions = observer.subscribe(K.transitions_all(), capacity=16)
    alive = observer.watch_alive(K.alive_all())

    actor_host = client(d, d.actor_config, buses)
    # The actor host's own traffic goes through: it is connected and routed, not shut out.
    assert wait_until(lambda: actor_host.has_subscribers(K.transitions(7)), 10)
    actor_host.put(K.transitions(7), b"chunk of actor 7")
    assert transitions.recv(timeout_s=10) == (K.transitions(7), b"chunk of actor 7")
    actor_token = actor_host.declare_alive(K.alive("actor", 7))
    assert wait_until(lambda: alive.alive() == {K.alive("actor", 7)}, 10), alive.alive()

    # Everything the actors obey, sent by the actor host's user: the router drops it.
    for key in obeyed:
        actor_host.put(key, b"forged by an actor host")
    forged_token = actor_host.declare_alive(K.alive("learner", 0))
    forged_server = actor_host.serve(K.weights_latest(), lambda: b"forged latest weights")
    forged_end = actor_host.serve(K.run_finished(), lambda: b"forged end of the run")
    assert observer.query(K.weights_latest(), timeout_s=2.0) is None
    assert observer.query(K.run_finished(), timeout_s=2.0) is None
    time.sleep(1.0)  # what the router let through would have arrived by now
    assert {key: drain(sub) for key, sub in subs.items()} == {key: [] for key in obeyed}
    assert alive.alive() == {K.alive("actor", 7)}, "the actor host declared the learner alive"

    # The control: the same messages from the learner's user arrive, so the drops above were
    # the access control's doing, not a link that was not up yet.
    learner = client(d, d.learner_config, buses, mode="peer")
    for key in obeyed:
        assert wait_until(lambda key=key: learner.has_subscribers(key), 10), key
        learner.put(key, b"from the learner")
    for key, sub in subs.items():
        assert sub.recv(timeout_s=10) == (key, b"from the learner"), key
        assert drain(sub) == [], key
    learner_token = learner.declare_alive(K.alive("learner", 0))
    assert wait_until(lambda: alive.alive() == {K.alive("actor", 7), K.alive("learner", 0)}, 10), (
        alive.alive()
    )
    learner_server = learner.serve(K.weights_latest(), lambda: b"latest weights")
    assert wait_until(lambda: observer.query(K.weights_latest(), 1.0) == b"latest weights", 10)
    for handle in (
        learner_server,
        learner_token,
        forged_end,
        forged_server,
        forged_token,
        actor_token,
    ):
        handle.close()


def test_a_wrong_password_or_none_is_refused_by_the_router(deployment):
    d = deployment
    for config in (d.wrong_password_config, None):
        with pytest.raises(BusError, match="Unable to connect"):
            ZenohBus.open(
                "client", connect=[d.endpoint], config_file=config, connect_timeout_ms=1500
            ).close()


def test_a_real_actor_behind_the_router_ignores_an_actor_hosts_weights_and_run_finished(
    deployment, tmp_path, buses
):
    """Without a secret or keys (so nothing but the access control protects the run), a well
    formed frame with a huge version, and a run_finished of the live learner's epoch, sent with
    the actor host's user, change nothing; the same weights sent with the learner's user are
    adopted."""
    d = deployment
    common = ["--run-id", RUN_ID, *TINY, *SMALL_MODEL, "--set", "sac.utd_ratio=0.1"]
    learner = spawn_cli(
        [
            "learner",
            "--connect",
            d.endpoint,
            "--listen",
            f"tcp/127.0.0.1:{_free_port()}",
            "--zenoh-config",
            d.learner_config,
            "--run-dir",
            str(tmp_path / "run"),
            "--env-steps",
            "1000000",
            *common,
        ],
        tmp_path / "learner.log",
        ["env", "-u", "DCLPP_SECRET"],
    )
    actor = spawn_cli(
        [
            "actor",
            "--connect",
            d.endpoint,
            "--zenoh-config",
            d.actor_config,
            "--actors",
            "1",
            *common,
        ],
        tmp_path / "actor.log",
        ["env", "-u", "DCLPP_SECRET"],
    )
    w = StatusWatcher(d.endpoint, RUN_ID, zenoh_config=d.actor_config)
    logs = (tmp_path / "learner.log", tmp_path / "actor.log")
    try:
        assert w.wait_for(actor_has_weights, 120), json.dumps(w.latest)[-2000:] + "".join(
            p.read_text()[-2000:] for p in logs
        )
        pid = w.actors()[0]["pid"]
        real = decode_weights(w.bus.query(K.weights_latest(), timeout_s=5.0))
        forged = encode_weights(
            Weights(FORGED_VERSION, 0.5, True, dict(real.arrays), epoch=real.epoch)
        )
        finished = encode_control(
            replace(
                Control(pause=False, learner_updates=0, learner_inserts=0, epoch=real.epoch),
                counter=10**9,
                run_finished=True,
            )
        )
        for _ in range(3):  # the weights slot keeps one frame: a repeat beats displacement
            w.bus.put(K.weights(), forged)
            w.bus.put(K.control(), finished)
            w.pump(1.0)
        a = w.actors()[0]
        assert 0 <= a["policy_version"] < FORGED_VERSION, a
        assert a["weights_rejected"] == 0, "the router should drop them, not the actor"
        assert a["pid"] == pid and actor.poll() is None, "the actor stopped or restarted"

        as_learner = client(d, d.learner_config, buses, mode="peer")
        assert wait_until(lambda: as_learner.has_subscribers(K.weights()), 10)
        as_learner.put(K.weights(), forged)
        assert w.wait_for(
            lambda w: w.actors() and w.actors()[0]["policy_version"] == FORGED_VERSION, 20
        ), w.actors()
        assert learner.poll() is None and actor.poll() is None
    finally:
        w.close()
        kill_group(actor)
        kill_group(learner)
    for path in logs:
        assert "Traceback" not in path.read_text(), path.read_text()[-3000:]


def test_a_dictionary_left_at_the_example_password_is_refused(tmp_path):
    dictionary = tmp_path / "zenoh-users.txt"
    dictionary.write_text((SHIPPED / "zenoh-users.txt.example").read_text())
    router_config = tmp_path / "router-acl.json5"
    router_config.write_text(
        (SHIPPED / "router-acl.json5").read_text().replace(SHIPPED_DICTIONARY, str(dictionary))
    )
    with pytest.raises(BusError, match="dclpp-learner, dclpp-actor in .* still have the password"):
        make_config("router", config_file=str(router_config))


def test_an_actor_with_a_wrong_password_says_it_cannot_reach_the_router(deployment, tmp_path):
    """Refused by the router, an actor keeps retrying (the password may be fixed on the router's
    side) and says why, with the endpoint, instead of waiting silently inside Zenoh."""
    log = tmp_path / "actor.log"
    actor = spawn_cli(
        ["actor", "--connect", deployment.endpoint, "--run-id", RUN_ID]
        + ["--zenoh-config", deployment.wrong_password_config, "--actors", "1"],
        log,
    )
    try:
        line = f"actor cannot reach {deployment.endpoint}"
        assert wait_until(lambda: line in log.read_text(), 60, 0.2), log.read_text()
        assert "refused this actor's user/password" in log.read_text()
        assert actor.poll() is None
    finally:
        kill_group(actor)
    assert "Traceback" not in log.read_text()
