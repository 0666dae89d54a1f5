"""ONNX export: onnxruntime equals the torch policy on recorded observations of every variant."""

import json

import numpy as np
import pytest
import torch

from dclpp_dist.cli import main
from dclpp_dist.config import VARIANTS
from dclpp_dist.deploy.export import STATE_LAYOUT, export_checkpoint, sidecar_path
from dclpp_dist.deploy.onnx_policy import OnnxPolicy, read_sidecar
from dclpp_dist.errors import UserError
from dclpp_dist.evaluation.evaluate import load_for_evaluation, make_policy
from dclpp_dist.sim import observation
from tests.deploy_helpers import deploy_config, write_policy_checkpoint

pytest.importorskip("onnxruntime")
N_OBSERVATIONS = 1000


@pytest.fixture(scope="module")
def recorded_scans():
    """1,000 raw scans (ranges, valid, radial and oracle relative velocities) and states,
    recorded from the environment under random actions (episodes of 60 steps)."""
    from dclpp_dist.sim.env import NavEnv

    cfg = deploy_config("g2")
    env = NavEnv(cfg.scenario, cfg.observation, run_seed=3)
    rng = np.random.default_rng(0)
    scans, states = [], []
    td = env.reset()
    while len(scans) < N_OBSERVATIONS:
        pose = env.world.robot_pose
        valid = env.last_valid.copy()
        scans.append(
            (
                env.last_ranges.copy(),
                valid,
                np.where(valid, env.world.lidar.radial_velocity, 0.0),
                env.relative_velocity_body(pose, valid),
            )
        )
        states.append(td["state"].numpy().copy())
        td.set("action", torch.as_tensor(rng.uniform(-1, 1, 2), dtype=torch.float32))
        nxt = env.step(td)["next"]
        td = env.reset() if bool(nxt["done"]) else nxt.select("points", "state").clone()
    angles = np.asarray(env.world.lidar.angle_list, dtype=np.float64).copy()
    return cfg, angles, scans, np.stack(states)


def _features(variant, cfg, angles, scans):
    s = cfg.scenario
    from dclpp_dist.sim.geometry import Rectangle

    footprint = Rectangle(s.robot_half_length_m, s.robot_half_width_m)
    return np.stack(
        [
            observation.observe(
                variant,
                r,
                angles,
                v,
                radial,
                rel,
                n_bins=cfg.observation.n_bins,
                range_max=s.lidar_range_max_m,
                footprint=footprint,
            )
            for r, v, radial, rel in scans
        ]
    )


@pytest.mark.parametrize("variant", VARIANTS)
def test_onnxruntime_equals_torch_policy_on_recorded_observations(
    tmp_path, recorded_scans, variant, one_torch_thread
):
    """The checkpoint's alpha (B0-Prec: beta, p) and lambda differ from a fresh network's, and the
    graph has no input for them: equality shows they are inside it."""
    cfg_rec, angles, scans, states = recorded_scans
    ckpt = write_policy_checkpoint(
        tmp_path / "run", variant, cfg=deploy_config(variant, tiny_model=False)
    )
    out = tmp_path / "policy.onnx"
    sidecar = export_checkpoint(ckpt, out)
    points = _features(variant, cfg_rec, angles, scans)
    loaded = load_for_evaluation(ckpt)
    policy = make_policy(loaded.config, loaded.weights)
    expected = np.stack([policy.act(p, s, deterministic=True) for p, s in zip(points, states)])
    onnx_policy = OnnxPolicy.load(out)
    got = onnx_policy.act_batch(points, states)  # one batch of 1,000: dynamic batch
    assert got.shape == (N_OBSERVATIONS, 2)
    assert np.abs(got - expected).max() <= 1e-5
    single = np.stack([onnx_policy.act(p, s) for p, s in zip(points[:50], states[:50])])
    assert np.abs(single - expected[:50]).max() <= 1e-5
    # The actions are not trivially constant: the comparison means something.
    spread = expected.std(axis=0)
    assert spread.max() > 0.05 and spread.min() > 0.005, spread
    assert sidecar["variant"] == variant and sidecar["checkpoint_step"] == 1000
    assert sidecar["state_layout"] == list(STATE_LAYOUT)
    assert read_sidecar(out) == json.loads(sidecar_path(out).read_text()) == sidecar
    assert np.array_equal(onnx_policy.angles_rad, angles)  # the sidecar rebuilds IR-SIM's beams


def test_checkpoint_of_another_format_is_a_user_error(tmp_path, capsys):
    ckpt = write_policy_checkpoint(tmp_path / "run", "b0")
    data = torch.load(ckpt, weights_only=True)
    data["format"] = 99
    torch.save(data, ckpt)
    with pytest.raises(UserError, match="format 99"):
        export_checkpoint(ckpt, tmp_path / "p.onnx")
    code = main(["export", str(ckpt), "--out", str(tmp_path / "p.onnx")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "format 99" in err, err
    assert not (tmp_path / "p.onnx").exists()


def test_export_command_writes_the_model_and_sidecar(tmp_path, capsys):
    ckpt = write_policy_checkpoint(tmp_path / "run", "e3")
    out = tmp_path / "e3.onnx"
    code = main(["export", str(ckpt), "--out", str(out), "--json"])
    stdout = capsys.readouterr().out
    assert code == 0
    assert len(stdout.strip().splitlines()) == 1  # the exporter's chatter stays off stdout
    doc = json.loads(stdout)
    assert doc["variant"] == "e3" and out.is_file() and sidecar_path(out).is_file()


def test_export_into_a_missing_directory_is_a_user_error(tmp_path):
    ckpt = write_policy_checkpoint(tmp_path / "run", "b0")
    with pytest.raises(UserError, match="does not exist"):
        export_checkpoint(ckpt, tmp_path / "nowhere" / "p.onnx")
