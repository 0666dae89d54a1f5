"""Learner: SAC update properties, equivalence with TorchRL's SACLoss, state round trips, Policy."""

import dataclasses
import io
import math

import numpy as np
import pytest
import torch

from dclpp_dist.benchmarks.learner import synthetic_transitions
from dclpp_dist.config import ModelConfig, SACConfig, load_config
from dclpp_dist.learning.learner import (
    DCLPSACLoss,
    Learner,
    PolicyWeights,
    make_naive_loss,
    motion_lambda_at,
)
from dclpp_dist.learning.models import Actor, Critic, QNetwork, mixture_mode
from dclpp_dist.learning.policy import Policy

MODEL = ModelConfig(motion_warmup_updates=4)
PAPER = dataclasses.replace(MODEL, reciprocal_floor_m=1e-8)
"""The paper-exact profile's eq. 5 (epsilon = 1e-8), whose blow-up the diagnostics must see."""
SAC = SACConfig()


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _batch(n=100, variant="b0", seed=0):
    return synthetic_transitions(n, variant, seed=seed)


def _critic_params(learner):
    return {k: v.detach().clone() for k, v in learner.critic.named_parameters()}


def test_step_gives_finite_losses_and_moves_every_parameter():
    torch.manual_seed(0)
    learner = Learner(MODEL, SAC, "b0")
    before = {
        **{f"a.{k}": v.detach().clone() for k, v in learner.actor.named_parameters()},
        **{f"c.{k}": v for k, v in _critic_params(learner).items()},
    }
    metrics = learner.step(_batch())
    for key in ("loss_actor", "loss_qvalue", "q1_mean", "q2_mean", "entropy", "motion_lambda"):
        assert math.isfinite(metrics[key]), key
    assert learner.updates == 1
    after = {
        **{f"a.{k}": v for k, v in learner.actor.named_parameters()},
        **{f"c.{k}": v for k, v in learner.critic.named_parameters()},
    }
    unmoved = [k for k in before if torch.equal(before[k], after[k])]
    assert unmoved == []


def test_actor_loss_leaves_critic_gradients_untouched_and_vice_versa():
    torch.manual_seed(0)
    learner = Learner(MODEL, SAC, "g2")
    learner.loss.motion_lambda.fill_(0.5)
    out = learner.loss(_batch(variant="g2"))
    out["loss_actor"].backward(retain_graph=True)
    assert all(p.grad is None or not p.grad.any() for p in learner.critic.parameters())
    assert any(p.grad is not None and p.grad.any() for p in learner.actor.parameters())
    learner.actor.zero_grad(set_to_none=True)
    out["loss_qvalue"].backward()
    assert all(p.grad is None for p in learner.actor.parameters())
    assert all(p.grad is not None and p.grad.any() for p in learner.critic.parameters())


def test_target_critic_moves_by_tau():
    torch.manual_seed(0)
    learner = Learner(MODEL, SAC, "b0")
    target = learner.loss.target_critic
    old = {k: v.detach().clone() for k, v in target.state_dict().items()}
    assert all(torch.equal(old[k], v) for k, v in learner.critic.state_dict().items())
    learner.step(_batch())
    learner.step(_batch(seed=1))
    tau = SAC.tau
    for k, _new_source in learner.critic.state_dict().items():
        assert not torch.equal(target.state_dict()[k], old[k])
    # One more step: target <- (1 - tau) target + tau critic, checked against the update rule.
    old = {k: v.detach().clone() for k, v in target.state_dict().items()}
    learner.step(_batch(seed=2))
    for k, source in learner.critic.state_dict().items():
        torch.testing.assert_close(target.state_dict()[k], (1 - tau) * old[k] + tau * source)


def test_motion_lambda_schedule():
    assert motion_lambda_at(0, 30_000) == 0.0
    assert motion_lambda_at(15_000, 30_000) == 0.5
    assert motion_lambda_at(30_000, 30_000) == 1.0
    assert motion_lambda_at(90_000, 30_000) == 1.0
    assert motion_lambda_at(5, 0) == 1.0
    torch.manual_seed(0)
    learner = Learner(MODEL, SAC, "f1")
    seen = [learner.step(_batch(variant="f1"))["motion_lambda"] for _ in range(6)]
    assert seen == [0.0, 0.25, 0.5, 0.75, 1.0, 1.0]
    assert learner.policy_weights().motion_lambda == 1.0


def test_g2_motion_layer_does_not_learn_while_lambda_is_zero():
    torch.manual_seed(0)
    learner = Learner(ModelConfig(motion_warmup_updates=1000), SAC, "g2")
    w = learner.critic.encoders[0].motion.weight.detach().clone()
    learner.step(_batch(variant="g2"))
    assert torch.equal(learner.critic.encoders[0].motion.weight, w)
    learner.step(_batch(variant="g2"))
    assert not torch.equal(learner.critic.encoders[0].motion.weight, w)


def test_termination_stops_bootstrapping_but_truncation_does_not():
    torch.manual_seed(0)
    learner = Learner(MODEL, SAC, "b0")
    batch = _batch()
    reward = batch["next", "reward"]
    for terminated, truncated in ((True, False), (False, True)):
        b = batch.clone()
        b["next", "terminated"].fill_(terminated)
        b["next", "truncated"].fill_(truncated)
        b["next", "done"].fill_(True)
        target = learner.loss(b)["target_mean"].item()
        if terminated:
            assert target == pytest.approx(reward.mean().item(), abs=1e-6)
        else:
            assert abs(target - reward.mean().item()) > 1e-3


def test_step_rejects_points_of_another_variant():
    learner = Learner(MODEL, SAC, "g2")
    with pytest.raises(ValueError, match="points"):
        learner.step(_batch(variant="b0"))


def test_policy_version_increases_only_after_updates():
    torch.manual_seed(0)
    learner = Learner(MODEL, SAC, "b0")
    assert learner.policy_weights().version == 0
    assert learner.policy_weights().version == 0
    learner.step(_batch())
    learner.step(_batch())
    assert learner.policy_weights().version == 1
    assert learner.policy_weights().version == 1
    learner.step(_batch())
    w = learner.policy_weights()
    assert w.version == 2
    assert all(a.dtype == np.float32 for a in w.arrays.values())
    assert set(w.arrays) == set(learner.actor.state_dict())


def test_state_dict_round_trip_resumes_identically():
    torch.manual_seed(0)
    a = Learner(MODEL, SAC, "g2")
    for i in range(3):
        a.step(_batch(variant="g2", seed=i))
    a.policy_weights()
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    torch.manual_seed(123)
    b = Learner(MODEL, SAC, "g2")
    b.load_state_dict(torch.load(buf))
    assert (b.updates, b.version, b.motion_lambda) == (a.updates, a.version, a.motion_lambda)

    policies = []
    for learner in (a, b):
        p = Policy(MODEL, "g2")
        p.load_weights(learner.policy_weights())
        policies.append(p)
    obs = _batch(5, "g2", seed=9)
    for i in range(5):
        pts, st = obs["points"][i].numpy(), obs["state"][i].numpy()
        acts = [p.act(pts, st, deterministic=True) for p in policies]
        np.testing.assert_array_equal(acts[0], acts[1])
    assert policies[0].version == policies[1].version == a.version

    batch = _batch(variant="g2", seed=5)
    torch.manual_seed(7)
    ma = a.step(batch.clone())
    torch.manual_seed(7)
    mb = b.step(batch.clone())
    assert ma == mb
    for (k, x), y in zip(a.loss.state_dict().items(), b.loss.state_dict().values()):
        assert torch.equal(x, y), k
    with pytest.raises(ValueError, match="variant"):
        Learner(MODEL, SAC, "f1").load_state_dict(a.state_dict())


def test_policy_acts_like_the_learner_actor():
    torch.manual_seed(0)
    learner = Learner(MODEL, SAC, "f1")
    learner.step(_batch(variant="f1"))
    policy = Policy(MODEL, "f1")
    with pytest.raises(RuntimeError):
        policy.act(np.zeros((90, 4), np.float32), np.zeros(8, np.float32), True)
    w = learner.policy_weights()
    policy.load_weights(w)
    assert policy.motion_lambda == w.motion_lambda == 0.25
    obs = _batch(3, "f1", seed=4)
    lam = torch.tensor(w.motion_lambda)
    with torch.no_grad():
        logits, loc, _ = learner.actor(obs["points"], obs["state"], lam)
        expected = mixture_mode(logits, loc).numpy()
    for i in range(3):
        act = policy.act(obs["points"][i].numpy(), obs["state"][i].numpy(), deterministic=True)
        assert act.shape == (2,) and act.dtype == np.float32
        np.testing.assert_allclose(act, expected[i], rtol=1e-5, atol=1e-6)
        draws = [
            policy.act(
                obs["points"][i].numpy(), obs["state"][i].numpy(), False, np.random.default_rng(3)
            )
            for _ in range(2)
        ]
        np.testing.assert_array_equal(draws[0], draws[1])
        assert np.all(np.abs(draws[0]) <= 1.0)
        g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
        np.testing.assert_array_equal(
            policy.act(obs["points"][i].numpy(), obs["state"][i].numpy(), False, g1),
            policy.act(obs["points"][i].numpy(), obs["state"][i].numpy(), False, g2),
        )


def test_policy_rejects_mismatched_weights():
    learner = Learner(MODEL, SAC, "b0")
    w = learner.policy_weights()
    policy = Policy(MODEL, "b0")
    name = next(iter(w.arrays))
    missing = {k: v for k, v in w.arrays.items() if k != name}
    extra = {**w.arrays, "surprise": np.zeros(3, np.float32)}
    reshaped = {**w.arrays, name: np.zeros((7,), np.float32)}
    for arrays in (missing, extra, reshaped):
        with pytest.raises(ValueError):
            policy.load_weights(dataclasses.replace(w, arrays=arrays))
    with pytest.raises(ValueError):
        policy.load_weights(dataclasses.replace(w, motion_lambda=float("nan")))
    with pytest.raises(ValueError):
        policy.load_weights(Learner(MODEL, SAC, "g2").policy_weights())
    assert policy.version is None
    policy.load_weights(w)
    assert policy.version == 0


# --- DCLPSACLoss against torchrl's SACLoss on an unshared critic ------------------------------


def _copy_unshared_critic(critic: Critic, params) -> None:
    """Write the two (encoder, head) halves of `critic` into SACLoss's stacked Q parameters."""
    with torch.no_grad():
        for i in range(2):
            for name, value in critic.encoders[i].state_dict().items():
                params.get(("module", "encoder", *name.split(".")))[i].copy_(value)
            for layer_idx, layer in enumerate(critic.heads.hidden):
                params.get(("module", "trunk", str(2 * layer_idx), "weight"))[i].copy_(
                    layer.weight[i]
                )
                params.get(("module", "trunk", str(2 * layer_idx), "bias"))[i].copy_(
                    layer.bias[i, 0]
                )
            params.get(("module", "out", "weight"))[i].copy_(critic.heads.out.weight[i])
            params.get(("module", "out", "bias"))[i].copy_(critic.heads.out.bias[i, 0])


@pytest.mark.filterwarnings("ignore:No target network updater")
def test_dclp_loss_matches_torchrl_sacloss_on_an_unshared_critic():
    torch.manual_seed(0)
    variant, lam = "g2", 0.4
    actor = Actor(MODEL, variant)
    critic = Critic(MODEL, variant, shared_encoder=False)
    ours = DCLPSACLoss(actor, critic, SAC)
    with torch.no_grad():  # make the critic differ from its target (offsets stay >= 0)
        for name, p in critic.named_parameters():
            p.add_(0.05 * (torch.rand_like(p) if "encoding" in name else torch.randn_like(p)))
    ours.motion_lambda.fill_(lam)
    ref = make_naive_loss(actor, QNetwork(MODEL, variant, point_layer="linear"), SAC)
    _copy_unshared_critic(critic, ref.qvalue_network_params)
    _copy_unshared_critic(ours.target_critic, ref.target_qvalue_network_params)

    batch = _batch(64, variant, seed=3)
    batch["next", "terminated"][:8] = True
    batch["next", "done"][:8] = True
    ref_batch = batch.clone()
    ref_batch["motion_lambda"] = torch.full((64, 1), lam)
    ref_batch["next", "motion_lambda"] = torch.full((64, 1), lam)

    results = []
    for loss, data, _critic_grads in (
        (ours, batch, lambda: {k: p.grad for k, p in critic.named_parameters()}),
        (ref, ref_batch, None),
    ):
        actor.zero_grad(set_to_none=True)
        torch.manual_seed(11)
        out = loss(data)
        (out["loss_actor"] + out["loss_qvalue"]).backward()
        actor_grads = {k: p.grad.clone() for k, p in actor.named_parameters()}
        results.append((out, actor_grads))
    (out_a, grads_a), (out_b, grads_b) = results
    for key in ("loss_actor", "loss_qvalue", "entropy", "alpha"):
        torch.testing.assert_close(out_a[key], out_b[key], rtol=1e-5, atol=1e-6)
    for k in grads_a:
        torch.testing.assert_close(grads_a[k], grads_b[k], rtol=1e-4, atol=1e-6)
    # Critic gradients: ours per half, SACLoss stacked per Q network.
    ref_grads = ref.qvalue_network_params.apply(lambda p: p.grad)
    for i in range(2):
        for name, p in critic.encoders[i].named_parameters():
            torch.testing.assert_close(
                p.grad,
                ref_grads.get(("module", "encoder", *name.split(".")))[i],
                rtol=1e-4,
                atol=1e-6,
            )
        out_w = ref_grads.get(("module", "out", "weight"))[i]
        torch.testing.assert_close(critic.heads.out.weight.grad[i], out_w, rtol=1e-4, atol=1e-6)
        first = ref_grads.get(("module", "trunk", "0", "weight"))[i]
        torch.testing.assert_close(
            critic.heads.hidden[0].weight.grad[i], first, rtol=1e-4, atol=1e-6
        )
    torch.testing.assert_close(batch["td_error"], ref_batch["td_error"], rtol=1e-5, atol=1e-5)


def test_policy_weights_is_a_frozen_dataclass():
    w = PolicyWeights(1, 0.5, {})
    with pytest.raises(dataclasses.FrozenInstanceError):
        w.version = 2


@pytest.mark.parametrize("flags", [[], ["--naive"], ["--compare"]])
def test_learner_benchmark_prints_its_json_last(flags, capsys):
    import argparse
    import json

    from dclpp_dist.benchmarks import learner as bench

    parser = argparse.ArgumentParser()
    bench.register(parser.add_subparsers())
    argv = ["learner", "--updates", "5", "--warmup", "1", "--fill", "200", "--variant", "f1"]
    args = parser.parse_args(argv + flags)
    assert args.handler(args) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["updates_per_s"] > 0 and result["naive"] is ("--naive" in flags)
    assert (result["batch_size"], result["device"], result["variant"], result["threads"]) == (
        100,
        "cpu",
        "f1",
        1,
    )
    assert ("speedup" in result) is ("--compare" in flags)
    assert result["warmup_updates"] == 1 and result["warmup_s"] > 0
    assert result["wall_ms_per_update"] == pytest.approx(
        1000 * result["seconds"] / result["updates"], rel=1e-3
    )
    assert 0 < result["sample_ms_per_update"] < result["wall_ms_per_update"]
    assert result["meets_goal"] is (result["updates_per_s"] >= result["goal_updates_per_s"])
    # CUDA-only figures are null on the CPU, never made up.
    assert [result[k] for k in ("gpu_ms_per_update", "kernels_per_update", "peak_memory_mib")] == [
        None,
        None,
        None,
    ]


def test_learner_benchmark_warms_up_past_compilation_and_capture(monkeypatch, capsys):
    import argparse
    import json

    from dclpp_dist.benchmarks import learner as bench

    # A learner that would compile or capture for 7 updates: none of them may be timed.
    monkeypatch.setattr(Learner, "warmup_updates", property(lambda self: 7))
    parser = argparse.ArgumentParser()
    bench.register(parser.add_subparsers())
    args = parser.parse_args(
        [
            "learner",
            "--updates",
            "2",
            "--fill",
            "200",
            "--variant",
            "f1",
            "--set",
            "model.encoder_channels=[8]",
            "--set",
            "model.hidden_width=16",
        ]
    )
    assert args.handler(args) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["warmup_updates"] == 7 + bench.EAGER_WARMUP_UPDATES


# ---- CUDA (skipped without a GPU; `launch/gpu_check.sh` runs them) ----------------------------

cuda = pytest.mark.skipif(
    not torch.cuda.is_available(), reason="needs a CUDA device (torch.cuda.is_available() is False)"
)


def _cuda_replay(tmp_path, variant="b0", prefetch=0):
    from dclpp_dist.config import ReplayConfig
    from dclpp_dist.learning.replay import make_replay

    rb = make_replay(
        ReplayConfig(capacity=2000, prefetch_batches=prefetch),
        tmp_path / "replay",
        SAC.batch_size,
        "cuda",
    )
    rb.extend(_batch(2000, variant))
    return rb


def _all_params(learner):
    return {
        **{f"a.{k}": v.detach().cpu().clone() for k, v in learner.actor.named_parameters()},
        **{f"c.{k}": v.detach().cpu().clone() for k, v in learner.critic.named_parameters()},
        **{
            f"t.{k}": v.detach().cpu().clone()
            for k, v in learner.loss.target_critic.named_parameters()
        },
    }


def _unmoved(before, after):
    return [k for k in before if torch.equal(before[k], after[k])]


@cuda
def test_cuda_static_batch_takes_one_pinned_transfer_per_batch(tmp_path):
    from dclpp_dist.learning.static_batch import StaticBatch

    rb = _cuda_replay(tmp_path, prefetch=2)
    static = StaticBatch(rb.sample(), "cuda")
    assert static.buffer.is_cuda
    for _ in range(3):
        batch = rb.sample()
        assert batch.device == torch.device("cpu") and not batch["points"].is_pinned()
        static.copy_(batch)
        for key in static.keys:
            assert torch.equal(static.batch.get(key).cpu(), batch.get(key)), key


@cuda
@pytest.mark.parametrize("variant", ["b0", "g2"])
def test_cuda_200_updates_stay_finite_move_everything_and_act_like_the_cpu_policy(
    tmp_path, variant
):
    torch.manual_seed(0)
    learner = Learner(MODEL, SAC, variant, device="cuda")
    assert learner.device.type == "cuda" and learner.device.index is not None
    rb = _cuda_replay(tmp_path, variant, prefetch=2)
    before = _all_params(learner)
    for _ in range(200):
        learner.update(rb.sample())
    metrics = learner.last_metrics()
    assert metrics["updates"] == 200.0 and metrics["motion_lambda"] == 1.0
    assert all(math.isfinite(v) for v in metrics.values()), metrics
    assert _unmoved(before, _all_params(learner)) == []

    w = learner.policy_weights()
    assert all(isinstance(a, np.ndarray) and a.dtype == np.float32 for a in w.arrays.values())
    policy = Policy(MODEL, variant)
    policy.load_weights(w)
    obs = _batch(4, variant, seed=4)
    with torch.no_grad():
        logits, loc, _ = learner.actor(
            obs["points"].cuda(), obs["state"].cuda(), torch.tensor(w.motion_lambda, device="cuda")
        )
        expected = mixture_mode(logits, loc).cpu().numpy()
    for i in range(4):
        act = policy.act(obs["points"][i].numpy(), obs["state"][i].numpy(), deterministic=True)
        np.testing.assert_allclose(act, expected[i], rtol=1e-3, atol=1e-4)


@cuda
@pytest.mark.parametrize("cudagraphs", [False, True])
def test_cuda_updates_do_not_synchronise_with_the_host(tmp_path, cudagraphs):
    learner = Learner(MODEL, dataclasses.replace(SAC, cudagraphs=cudagraphs), "g2", device="cuda")
    rb = _cuda_replay(tmp_path, "g2")
    for _ in range(learner.warmup_updates + 3):  # lazy state, allocator, pinned blocks, capture
        learner.update(rb.sample())
    assert learner.captured is cudagraphs
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        for _ in range(10):
            learner.update(rb.sample())
    finally:
        torch.cuda.set_sync_debug_mode("default")
    assert math.isfinite(learner.last_metrics()["loss_qvalue"])


def _eager_q_means(learner, batch):
    """Q means of the batch's own actions and its reward mean, by an eager forward pass."""
    b = batch.to(learner.device)
    lam = torch.tensor(learner.motion_lambda, device=learner.device)
    with torch.no_grad():
        q = learner.critic(b["points"], b["state"], b["action"], lam)  # (2, B)
    return q.mean(-1).tolist() + [b["next", "reward"].mean().item()]


@cuda
@pytest.mark.parametrize("prefetch", [0, 4])
def test_cuda_graph_replay_reads_the_new_batch(tmp_path, prefetch):
    # The Q means of a batch's actions are computed before the optimiser steps, with no random
    # draw: a replay that read a stale batch would report another batch's values.
    from dclpp_dist.learning.replay import drain_prefetch

    torch.manual_seed(0)
    learner = Learner(MODEL, dataclasses.replace(SAC, cudagraphs=True), "b0", device="cuda")
    rb = _cuda_replay(tmp_path, prefetch=prefetch)
    learner.before_capture = lambda: drain_prefetch(rb)
    for _ in range(learner.warmup_updates):
        learner.update(rb.sample())
    assert learner.captured
    for seed in range(5):
        batch = _batch(seed=100 + seed)
        expected = _eager_q_means(learner, batch)
        metrics = learner.step(batch)
        got = [metrics["q1_mean"], metrics["q2_mean"], metrics["reward_mean"]]
        np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-5)


@cuda
def test_cuda_graph_updates_keep_training_after_capture(tmp_path):
    torch.manual_seed(0)
    learner = Learner(MODEL, dataclasses.replace(SAC, cudagraphs=True), "b0", device="cuda")
    rb = _cuda_replay(tmp_path)
    for _ in range(learner.warmup_updates + 4):  # warm-up calls, then the capture
        learner.update(rb.sample())
    before = _all_params(learner)
    for _ in range(20):
        learner.update(rb.sample())
    metrics = learner.last_metrics()
    assert all(math.isfinite(v) for v in metrics.values()), metrics
    # Replays of the captured graph must update the real parameters, not copies.
    assert _unmoved(before, _all_params(learner)) == []
    policy = Policy(MODEL, "b0")
    policy.load_weights(learner.policy_weights())
    actor_now = {k: v.detach().cpu() for k, v in learner.actor.state_dict().items()}
    for k, v in policy.actor.state_dict().items():
        assert torch.equal(v, actor_now[k]), k


@cuda
def test_cuda_learner_state_resumes_on_the_cpu(tmp_path):
    torch.manual_seed(0)
    gpu = Learner(MODEL, SAC, "f1", device="cuda")
    rb = _cuda_replay(tmp_path, "f1")
    for _ in range(5):
        gpu.update(rb.sample())
    buf = io.BytesIO()
    torch.save(gpu.state_dict(), buf)
    buf.seek(0)
    cpu = Learner(MODEL, SAC, "f1")
    cpu.load_state_dict(torch.load(buf, map_location="cpu"))
    assert (cpu.updates, cpu.version) == (gpu.updates, gpu.version)
    for (k, x), y in zip(gpu.loss.state_dict().items(), cpu.loss.state_dict().values()):
        torch.testing.assert_close(x.cpu(), y, msg=k)
    metrics = cpu.step(_batch(variant="f1"))
    assert math.isfinite(metrics["loss_qvalue"])


# ---- collapse diagnostics (issue: the faithful B0 critic blows up on d + alpha <= 1e-8) -------


def _clear_batch(n=100, seed=0):
    """A b0 batch whose clearances are all >= 5 cm."""
    batch = _batch(n, "b0", seed=seed)
    for key in ("points", ("next", "points")):
        points = batch.get(key).clone()
        points[..., 2].clamp_(min=0.05)
        batch.set(key, points)
    return batch


def _batch_with_return_inside_footprint(n=100, seed=0):
    batch = _clear_batch(n, seed)
    points = batch.get("points").clone()
    points[3, 7, 2] = 0.0  # one noisy return with zero clearance
    batch.set("points", points)
    return batch


def test_metrics_report_largest_phi_clip_fraction_and_gradient_norms_per_window():
    torch.manual_seed(0)
    learner = Learner(PAPER, SAC, "b0")
    learner.update(_batch_with_return_inside_footprint())
    learner.update(_clear_batch(seed=1))  # no clipped input in the second update
    m = learner.last_metrics()
    # The window keeps the first update's phi = 1 / 1e-8 although the latest update had none.
    assert m["critic_phi_max"] == pytest.approx(1e8, rel=1e-3)
    assert m["actor_phi_max"] == pytest.approx(1e8, rel=1e-3)
    # One of 2 x 100 x 90 distances per update clipped in the first update, none in the second.
    assert m["critic_clip_fraction"] == pytest.approx(0.5 / (2 * 100 * 90), rel=1e-3)
    assert m["grad_norm_critic"] > 0 and m["grad_norm_actor"] > 0
    assert {"actor_alpha", "critic_alpha"} <= set(m)
    # Reading starts a new window: the next update alone has no clipped input.
    learner.update(_clear_batch(seed=2))
    m2 = learner.last_metrics()
    assert m2["critic_clip_fraction"] == 0.0
    assert m2["critic_phi_max"] < 1.0 / 0.04


def test_default_floor_bounds_phi_in_the_metrics():
    torch.manual_seed(0)
    learner = Learner(MODEL, SAC, "b0")
    m = learner.step(_batch_with_return_inside_footprint())
    assert m["critic_phi_max"] == pytest.approx(100.0, rel=1e-4)


def test_default_config_keeps_a_return_inside_the_footprint_finite_and_bounded():
    """The default eq. 5 (1 cm floor): one return with delta = 0 under a critic alpha of -0.03
    (d + alpha < 0, as faithful B0 reached in its warm start) leaves the losses, gradients and
    Adam state finite and small. With the paper's 1e-8 the same batch gives a critic gradient of
    ~2e16 and an Adam second moment for alpha of ~5e29, which real runs pushed past float32."""
    batch = _batch_with_return_inside_footprint()
    torch.manual_seed(0)
    learner = Learner(ModelConfig(), SACConfig(), "b0")  # every default, as `train` builds it
    with torch.no_grad():
        for encoder in learner.critic.encoders:
            encoder.encoding.alpha.fill_(-0.03)
    for _ in range(3):
        m = learner.step(batch)
        assert learner.nonfinite_problem() is None
        assert math.isfinite(m["loss_qvalue"]) and math.isfinite(m["loss_actor"])
        assert m["loss_qvalue"] < 1e3 and m["grad_norm_critic"] < 1e4
        grads = [p.grad for p in learner.critic.parameters() if p.grad is not None]
        assert all(torch.isfinite(g).all() for g in grads)
    for state in learner.critic_optim.state.values():
        assert all(torch.isfinite(v).all() for v in state.values() if torch.is_tensor(v))
    alpha = learner.critic.encoders[0].encoding.alpha
    assert learner.critic_optim.state[alpha]["exp_avg_sq"].item() < 1.0


def test_nonfinite_problem_names_the_optimiser_state_that_froze():
    torch.manual_seed(0)
    learner = Learner(MODEL, SAC, "b0")
    learner.step(_batch())
    assert learner.nonfinite_problem() is None
    health = learner.health()
    assert health["critic_optim_nonfinite"] == 0.0 and health["critic_exp_avg_sq_max"] > 0
    alpha = learner.critic.encoders[0].encoding.alpha
    learner.critic_optim.state[alpha]["exp_avg_sq"].fill_(float("inf"))
    problem = learner.nonfinite_problem()
    assert problem is not None
    assert "critic optimiser state exp_avg_sq" in problem and "encoding.alpha" in problem
    health = learner.health()
    assert health["critic_optim_nonfinite"] == 1.0
    assert health["critic_optim_nonfinite_encoding"] == 1.0  # alpha's, none elsewhere
    assert health["actor_optim_nonfinite_encoding"] == 0.0
    weight = next(p for n, p in learner.critic.named_parameters() if "encoding" not in n)
    learner.critic_optim.state[weight]["exp_avg_sq"].view(-1)[:2] = float("inf")
    health = learner.health()
    assert health["critic_optim_nonfinite"] == 3.0
    assert health["critic_optim_nonfinite_encoding"] == 1.0


def test_nonfinite_problem_sees_a_nan_loss():
    torch.manual_seed(0)
    learner = Learner(MODEL, SAC, "b0")
    batch = _batch()
    reward = batch.get(("next", "reward")).clone()
    reward[0] = float("nan")
    batch.set(("next", "reward"), reward)
    learner.update(batch)
    assert "non-finite" in learner.nonfinite_problem()


def test_critic_gradient_clip_bounds_the_step_but_logs_the_raw_norm():
    """sac.critic_max_grad_norm scales the critic's gradient to that norm before its Adam step,
    so the 1e-8 clip of eq. (5) cannot fill Adam's state with ~1e16 gradients; off by default."""
    batch = _batch_with_return_inside_footprint()
    sq = {}
    for max_norm in (0.0, 10.0):
        torch.manual_seed(0)
        learner = Learner(PAPER, dataclasses.replace(SAC, critic_max_grad_norm=max_norm), "b0")
        m = learner.step(batch)
        alpha = learner.critic.encoders[0].encoding.alpha
        sq[max_norm] = learner.critic_optim.state[alpha]["exp_avg_sq"].item()
        grads = [p.grad for p in learner.critic.parameters() if p.grad is not None]
        applied = torch.nn.utils.get_total_norm(grads).item()
        assert m["grad_norm_critic"] > 1e6  # the zero-clearance return's 1e16 slope
        if max_norm:
            assert applied == pytest.approx(max_norm, rel=1e-4)
        else:
            assert applied == pytest.approx(m["grad_norm_critic"], rel=1e-4)
        assert m["grad_norm_actor"] == pytest.approx(
            torch.nn.utils.get_total_norm(
                [p.grad for p in learner.actor.parameters() if p.grad is not None]
            ).item(),
            rel=1e-5,
        )
    # Adam's second moment after one step is (1 - beta2) g^2: <= 1e-3 * 10^2 with the clip.
    assert sq[10.0] <= 1e-3 * 10.0**2 * (1 + 1e-4)
    assert sq[0.0] > 1e6


def test_critic_gradient_clip_rejects_a_negative_norm():
    errors = load_config([], ["sac.critic_max_grad_norm=-1"]).validate()
    assert any("sac.critic_max_grad_norm must be >= 0" in e for e in errors)
    assert load_config([], ["sac.critic_max_grad_norm=1000"]).validate() == []
