"""DriveCore and DriveNode: the observation equals the env's, safety stops, malformed frames."""

import numpy as np
import pytest
import torch

from dclpp_dist.deploy.drive import DriveCore, DriveSettings
from dclpp_dist.deploy.drive_node import DriveNode
from dclpp_dist.deploy.export import make_sidecar
from dclpp_dist.deploy.onnx_policy import beam_angles
from dclpp_dist.transport.drive_messages import (
    Goal,
    Odometry,
    Scan,
    decode_command,
    decode_drive_status,
    encode_goal,
    encode_odometry,
    encode_scan,
)
from dclpp_dist.transport.keys import DriveKeys
from dclpp_dist.transport.local_bus import LocalBus
from tests.deploy_helpers import deploy_config


class RecordingPolicy:
    """Returns a fixed action and keeps what it was asked."""

    def __init__(self, variant, action=(0.0, 0.0)):
        cfg = deploy_config(variant)
        self.sidecar = make_sidecar(
            cfg, {"env_steps": 10, "policy_version": 1, "motion_lambda": 0.5}
        )
        self.angles_rad = beam_angles(self.sidecar)
        self.action = np.asarray(action, np.float32)
        self.calls = []

    def act(self, points, state):
        self.calls.append((points, state))
        return self.action


def _ready_core(variant="b0", action=(0.0, 0.0), settings=DriveSettings()):
    policy = RecordingPolicy(variant, action)
    core = DriveCore(policy, settings)
    core.on_frame("goal", encode_goal(Goal(5.0, 5.0, 2.0, 1.0)), 0.0)
    core.on_frame("odom", encode_odometry(Odometry(0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0)), 0.0)
    return core, policy


def _scan_frame(seq=0, n=540, variant="b0"):
    rng = np.random.default_rng(seq)
    extra = {}
    if variant == "f1":
        extra["radial_velocity_mps"] = rng.normal(size=n)
    if variant == "g2":
        extra["relative_velocity_body_mps"] = rng.normal(size=(n, 2))
    return encode_scan(
        Scan(seq, float(seq), rng.uniform(0.3, 15.0, n), rng.uniform(size=n) > 0.1, **extra)
    )


@pytest.mark.parametrize("variant", ["e3", "b0", "f1", "g2"])
def test_observation_and_state_equal_the_envs(variant):
    """Messages of a SimRobot, through encode/decode, give the env's points and state exactly."""
    from dclpp_dist.deploy.sim_robot import SimRobot
    from dclpp_dist.sim.env import NavEnv
    from dclpp_dist.transport.drive_messages import decode_goal, decode_odometry, decode_scan

    cfg = deploy_config(variant)
    env = NavEnv(cfg.scenario, cfg.observation, run_seed=1)
    robot = SimRobot(env)
    policy = RecordingPolicy(variant, action=(0.3, -0.4))
    core = DriveCore(policy)
    td = env.reset_task(4_000_002)
    core.on_goal(decode_goal(encode_goal(robot.goal())))
    rng = np.random.default_rng(0)
    for step in range(25):
        core.on_odometry(decode_odometry(encode_odometry(robot.odometry(step, 0.0))), 0.0)
        cmd = core.on_scan(decode_scan(encode_scan(robot.scan(step, 0.0))), 0.0)
        points, state = policy.calls[-1]
        assert np.array_equal(points, td["points"].numpy()), step
        assert np.array_equal(state, td["state"].numpy()), step
        assert not cmd.stop
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        td.set("action", torch.as_tensor(action))
        td = env.step(td)["next"]
        if bool(td["done"]):
            break


def test_commands_are_clipped_to_the_limits():
    core, _ = _ready_core(action=(3.0, -2.0))
    cmd = core.on_frame("scan", _scan_frame(), 0.01)
    assert (cmd.v_mps, cmd.omega_radps) == (1.0, -np.pi) and not cmd.stop
    core, _ = _ready_core(action=(-1.0, 0.5))
    cmd = core.on_frame("scan", _scan_frame(), 0.01)
    assert cmd.v_mps == 0.0 and cmd.omega_radps == pytest.approx(0.5 * np.pi)


def test_non_finite_action_is_a_policy_error_stop():
    core, _ = _ready_core(action=(np.nan, 0.0))
    cmd = core.on_frame("scan", _scan_frame(), 0.01)
    assert cmd.stop and cmd.reason == "policy_error" and cmd.v_mps == 0.0


def test_no_goal_and_no_odometry_give_zero_commands():
    core = DriveCore(RecordingPolicy("b0", (1.0, 1.0)))
    cmd = core.on_frame("scan", _scan_frame(0), 0.0)
    assert cmd.stop and cmd.reason == "no_goal" and (cmd.v_mps, cmd.omega_radps) == (0.0, 0.0)
    core.on_frame("goal", encode_goal(Goal(1.0, 1.0)), 0.0)
    cmd = core.on_frame("scan", _scan_frame(1), 0.05)
    assert cmd.stop and cmd.reason == "no_odometry"
    assert core.status(0.05)["state"] == "stopped" and core.status(0.05)["reason"] == "no_odometry"
    core.on_frame("odom", encode_odometry(Odometry(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)), 0.1)
    cmd = core.on_frame("scan", _scan_frame(2), 0.15)
    assert not cmd.stop and cmd.v_mps == 1.0 and core.status(0.15)["state"] == "driving"
    cmd = core.on_frame("scan", _scan_frame(3), 0.15 + 0.31)  # odometry now 0.36 s old
    assert cmd.stop and cmd.reason == "stale_odometry"


def test_scan_timeout_stops_repeatedly_and_recovers():
    core, _ = _ready_core(action=(1.0, 0.0))
    assert not core.on_frame("scan", _scan_frame(0), 0.0).stop
    assert core.tick(0.29) is None
    first = core.tick(0.31)
    assert first.stop and first.reason == "scan_timeout" and first.scan_seq == -1
    assert core.tick(0.35) is None  # repeated every stop_repeat_s, not each tick
    assert core.tick(0.42).reason == "scan_timeout"
    assert core.status(0.42)["state"] == "stopped"
    core.on_frame("odom", encode_odometry(Odometry(1, 0.5, 1.0, 1.0, 0.0, 0.0, 0.0)), 0.5)
    assert not core.on_frame("scan", _scan_frame(1), 0.5).stop
    assert core.status(0.5)["state"] == "driving" and core.tick(0.6) is None


def test_no_scan_at_all_stops_after_the_timeout():
    core = DriveCore(RecordingPolicy("b0"))
    assert core.tick(0.0) is None
    assert core.tick(0.31).reason == "no_scan"


@pytest.mark.parametrize("variant", ["b0", "f1", "g2"])
def test_malformed_frames_are_counted_and_ignored(variant):
    core, policy = _ready_core(variant, action=(0.5, 0.0))
    bad = [
        ("scan", b"\x00" * 7),
        ("scan", encode_goal(Goal(0.0, 0.0))),
        ("odom", b"DCLP" + b"\x00" * 40),
        ("goal", _scan_frame(0, variant=variant)),
        ("scan", _scan_frame(1, n=360, variant=variant)),
        ("weird", b""),
    ]
    if variant != "b0":
        bad.append(("scan", _scan_frame(2, variant="b0")))  # F1/G2 without their velocities
    for channel, payload in bad:
        assert core.on_frame(channel, payload, 0.01) is None
    status = core.status(0.01)
    assert status["malformed"] == len(bad) and status["scans"] == 0
    assert "beam_count" in status["malformed_by_reason"]
    cmd = core.on_frame("scan", _scan_frame(3, variant=variant), 0.02)  # still works
    assert not cmd.stop and cmd.v_mps == pytest.approx(0.75)
    assert core.goal == Goal(5.0, 5.0, 2.0, 1.0)  # the bad goal frame changed nothing


def test_node_answers_the_newest_scan_with_the_odometry_before_it():
    robot = LocalBus()
    node_bus = robot.connect()
    keys = DriveKeys("t/r")
    policy = RecordingPolicy("b0", (0.0, 0.0))
    clock = [0.0]
    node = DriveNode(node_bus, DriveCore(policy), keys, clock=lambda: clock[0])
    commands = robot.subscribe(keys.cmd_vel, capacity=64)
    statuses = robot.subscribe(keys.status, capacity=64)
    robot.put(keys.goal, encode_goal(Goal(3.0, 0.0)))
    for seq, x in ((0, 0.0), (1, 1.0)):
        robot.put(keys.odom, encode_odometry(Odometry(seq, 0.0, x, 0.0, 0.0, 0.0, 0.0)))
        robot.put(keys.scan, _scan_frame(seq))
    robot.put(keys.scan, b"junk")
    assert node.poll(0.1) == 1
    cmd = decode_command(commands.try_recv()[1])
    assert cmd.scan_seq == 1 and commands.try_recv() is None
    assert policy.calls[-1][1][0] == pytest.approx(2.0)  # goal distance from x = 1
    status = decode_drive_status(statuses.try_recv()[1])
    assert status["scans_skipped"] == 1 and status["state"] == "driving"
    clock[0] = 1.0
    node.poll(0.0)
    stop = decode_command(commands.try_recv()[1])
    assert stop.stop and stop.reason == "scan_timeout"
    assert decode_drive_status(statuses.try_recv()[1])["reason"] == "scan_timeout"
    node.close()
    last = decode_command(commands.try_recv()[1])
    assert last.stop and last.reason == "shutdown" and (last.v_mps, last.omega_radps) == (0, 0)


@pytest.mark.parametrize(
    "argv,message",
    [
        (
            ["drive", "--policy", "/nonexistent/p.onnx", "--connect", "tcp/127.0.0.1:7447"],
            "policy not found",
        ),
        (["drive", "--policy", "p.onnx", "--connect", "bogus"], "expected PROTO/HOST:PORT"),
        (
            ["drive", "--policy", "p.onnx", "--connect", "tcp/127.0.0.1:7447", "--prefix", "a/*"],
            "--prefix",
        ),
        (
            [
                "drive",
                "--policy",
                "p.onnx",
                "--connect",
                "tcp/127.0.0.1:7447",
                "--scan-timeout-s",
                "0",
            ],
            "positive",
        ),
        (["export", "/nonexistent/step_000000100.pt"], "checkpoint not found"),
    ],
)
def test_drive_and_export_mistakes_are_one_line_exit_2(argv, message, capsys):
    from dclpp_dist.cli import main

    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own checks exit from inside parse_args
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and message in err, err


def test_a_policy_without_its_sidecar_is_a_user_error(tmp_path, capsys):
    from dclpp_dist.cli import main

    (tmp_path / "p.onnx").write_bytes(b"onnx?")
    code = main(["drive", "--policy", str(tmp_path / "p.onnx"), "--connect", "tcp/127.0.0.1:1"])
    err = capsys.readouterr().err
    assert code == 2 and "sidecar not found" in err and len(err.strip().splitlines()) == 1


def test_a_policy_that_raises_gives_a_stop_not_a_crash():
    class Broken(RecordingPolicy):
        def act(self, points, state):
            raise RuntimeError("onnxruntime failed")

    policy = Broken("b0")
    core = DriveCore(policy)
    core.on_frame("goal", encode_goal(Goal(5.0, 5.0)), 0.0)
    core.on_frame("odom", encode_odometry(Odometry(0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0)), 0.0)
    cmd = core.on_frame("scan", _scan_frame(), 0.01)
    assert cmd.stop and cmd.reason == "policy_error" and (cmd.v_mps, cmd.omega_radps) == (0, 0)
    assert core.status(0.01)["malformed_by_reason"] == {"unusable_scan": 1}
