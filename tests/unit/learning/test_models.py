"""Networks: encodings (eqs. 5, 9), motion fusion (eqs. 7, 8), max-pool backward, mixture density."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from dclpp_dist.config import STATE_DIM, VARIANT_CHANNELS, ModelConfig
from dclpp_dist.learning.models import (
    Actor,
    Critic,
    PointEncoder,
    PowerReciprocalEncoding,
    ReciprocalEncoding,
    TanhGaussianMixture,
    max_pool_linear,
    mixture_mode,
    reciprocal_clip,
)

CFG = ModelConfig()


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _points(b, variant, seed=0):
    g = torch.Generator().manual_seed(seed)
    p = torch.rand(b, 90, VARIANT_CHANNELS[variant], generator=g)
    theta = torch.rand(b, 90, generator=g) * 2 * math.pi
    p[..., 0], p[..., 1] = theta.cos(), theta.sin()
    return p


def test_reciprocal_values_and_straight_through_gradient():
    alpha = torch.zeros((), requires_grad=True)
    d = torch.tensor([0.0, 0.5, 2.0])
    phi = reciprocal_clip(d, alpha)
    assert phi.tolist() == pytest.approx([1e8, 2.0, 0.5], rel=1e-6)
    grads = [torch.autograd.grad(phi[i], alpha, retain_graph=True)[0].item() for i in range(3)]
    # Below the clip the derivative is that of 1/x at the clipped value, not zero.
    assert grads[0] == pytest.approx(-1e16, rel=1e-5)
    assert grads[1] == pytest.approx(-4.0, rel=1e-6)
    assert grads[2] == pytest.approx(-0.25, rel=1e-6)


def test_reciprocal_floor_bounds_phi_and_its_gradient():
    # model.reciprocal_floor_m = 0.01 (the default): a return inside the footprint
    # gives phi = 100 and d phi / d alpha = -1e4 instead of 1e8 and -1e16.
    enc = ReciprocalEncoding(floor_m=0.01)
    d = torch.tensor([-0.3, 0.0, 0.005, 0.5])
    phi = enc(d)
    assert phi.tolist() == pytest.approx([100.0, 100.0, 100.0, 2.0], rel=1e-6)
    grad = torch.autograd.grad(phi[0], enc.alpha)[0].item()
    assert grad == pytest.approx(-1e4, rel=1e-5)
    assert enc.clipped(d).tolist() == [True, True, True, False]
    with pytest.raises(ValueError):
        ReciprocalEncoding(floor_m=0.0)


def test_model_config_floor_reaches_every_encoder():
    cfg = dataclasses.replace(CFG, reciprocal_floor_m=0.01)
    actor, critic = Actor(cfg, "b0"), Critic(cfg, "e3")
    assert actor.encoder.encoding.floor_m == 0.01
    assert critic.encoders[0].encoding.floor_m == 0.01
    paper = dataclasses.replace(CFG, reciprocal_floor_m=1e-8)
    assert Actor(paper, "b0").encoder.encoding.floor_m == 1e-8


def test_reciprocal_offset_starts_at_zero_and_is_separate_per_network():
    actor, critic = Actor(CFG, "b0"), Critic(CFG, "b0")
    assert actor.encoder.encoding.alpha.item() == 0.0
    assert critic.encoders[0].encoding.alpha.item() == 0.0
    assert actor.encoder.encoding.alpha is not critic.encoders[0].encoding.alpha
    assert len(Critic(CFG, "b0").encoders) == 1  # one critic encoder for both Q heads


def test_power_reciprocal_initial_values():
    enc = PowerReciprocalEncoding()
    assert enc.beta.item() == pytest.approx(0.5, abs=1e-6)
    assert enc.p.item() == pytest.approx(1.1, abs=1e-6)
    out = enc(torch.tensor([0.5, 0.0, 1.5]))
    # (0.5 + 0.5)^0.1 / (d + 0.5)^1.1
    expected = [1.0, 0.5**-1.1, 2.0**-1.1]
    assert out.tolist() == pytest.approx(expected, rel=1e-5)


def test_power_reciprocal_constraints_hold_after_many_steps():
    enc = PowerReciprocalEncoding()
    opt = torch.optim.Adam(enc.parameters(), lr=1.0)
    for _ in range(300):
        # Pushes beta down and p up as hard as possible.
        loss = enc.beta - enc.p
        opt.zero_grad()
        loss.backward()
        opt.step()
        assert enc.beta.item() > 0.1 and 1.0 < enc.p.item() < 2.0
    for u, w in [(-1e4, 1e4), (1e4, -1e4), (-200.0, 200.0)]:
        enc.beta_raw.data.fill_(u)
        enc.p_raw.data.fill_(w)
        assert enc.beta.item() > 0.1 and 1.0 < enc.p.item() < 2.0
        assert torch.isfinite(enc(torch.tensor([0.0, 10.0]))).all()


def test_f1_feature_is_q_of_eq7():
    enc = PointEncoder("f1")
    pts = torch.tensor([[[1.0, 0.0, 0.5, 0.4], [0.0, 1.0, 0.25, 0.0]]])
    z = enc.point_features(pts, torch.tensor(0.5))
    assert z.shape == (1, 2, 3)
    # phi(0.5) (1 + 0.5 * 0.4) = 2 * 1.2; phi(0.25) (1 + 0) = 4
    assert z[0, :, 2].tolist() == pytest.approx([2.4, 4.0], rel=1e-6)
    assert z[0, :, :2].tolist() == [[1.0, 0.0], [0.0, 1.0]]


def test_g2_triplet_enters_first_layer_scaled_by_lambda():
    torch.manual_seed(0)
    enc = PointEncoder("g2")
    pts = _points(3, "g2")
    moved = pts.clone()
    moved[..., 3:] = torch.rand_like(moved[..., 3:])
    zero = torch.tensor(0.0)
    assert torch.equal(enc(pts, zero), enc(moved, zero))
    one = torch.tensor(0.7)
    assert not torch.allclose(enc(pts, one), enc(moved, one))
    # By hand: first layer pre-activation W z + b + lambda (W_m f + b_m), then the rest.
    z = enc.point_features(pts, one)
    h = enc.layers[0](z) + 0.7 * enc.motion(pts[..., 3:6])
    h = enc.layers[1](torch.relu(h))
    expected = torch.relu(enc.layers[2](torch.relu(h))).amax(1)
    torch.testing.assert_close(enc(pts, one), expected, rtol=1e-5, atol=1e-5)


def test_per_sample_lambda_matches_scalar_lambda():
    torch.manual_seed(0)
    for variant in ("f1", "g2"):
        enc = PointEncoder(variant)
        pts = _points(4, variant)
        torch.testing.assert_close(enc(pts, torch.tensor(0.3)), enc(pts, torch.full((4, 1), 0.3)))


def test_max_pool_linear_matches_dense_form_in_value_and_gradient():
    torch.manual_seed(0)
    h = torch.randn(5, 90, 64, requires_grad=True)
    w = torch.randn(128, 64, requires_grad=True)
    b = torch.randn(128, requires_grad=True)
    g = torch.randn(5, 128)
    fast = max_pool_linear(h, w, b)
    grads_fast = torch.autograd.grad(fast, (h, w, b), g)
    dense = (h @ w.t() + b).max(1).values
    grads_dense = torch.autograd.grad(dense, (h, w, b), g)
    torch.testing.assert_close(fast, dense)
    for a, e in zip(grads_fast, grads_dense):
        torch.testing.assert_close(a, e, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("variant", sorted(VARIANT_CHANNELS))
def test_linear_and_conv1d_encoders_compute_the_same_map(variant):
    torch.manual_seed(0)
    lin, conv = (
        PointEncoder(variant, point_layer="linear"),
        PointEncoder(variant, point_layer="conv1d"),
    )
    conv_state = {k: v.reshape(conv.state_dict()[k].shape) for k, v in lin.state_dict().items()}
    conv.load_state_dict(conv_state)
    pts, lam = _points(4, variant), torch.tensor(0.6)
    torch.testing.assert_close(lin(pts, lam), conv(pts, lam), rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("channels", [(8,), (8, 16)])
@pytest.mark.parametrize("variant", sorted(VARIANT_CHANNELS))
def test_short_encoders_match_the_conv1d_form_in_value_and_gradient(variant, channels):
    torch.manual_seed(0)
    lin = PointEncoder(variant, channels, point_layer="linear")
    conv = PointEncoder(variant, channels, point_layer="conv1d")
    conv.load_state_dict(
        {k: v.reshape(conv.state_dict()[k].shape) for k, v in lin.state_dict().items()}
    )
    pts, lam = _points(4, variant), torch.tensor(0.6)
    out_lin, out_conv = lin(pts, lam), conv(pts, lam)
    assert out_lin.shape == (4, channels[-1])
    torch.testing.assert_close(out_lin, out_conv, rtol=1e-4, atol=1e-4)
    g = torch.randn(4, channels[-1])
    grads_lin = torch.autograd.grad(out_lin, list(lin.parameters()), g)
    grads_conv = torch.autograd.grad(out_conv, list(conv.parameters()), g)
    for a, e in zip(grads_lin, grads_conv):
        torch.testing.assert_close(a, e.reshape(a.shape), rtol=1e-4, atol=1e-4)


def test_actor_and_critic_build_with_one_encoder_layer():
    cfg = ModelConfig(encoder_channels=(8,))
    actor, critic = Actor(cfg, "b0"), Critic(cfg, "b0")
    pts, state, lam = _points(3, "b0"), torch.randn(3, STATE_DIM), torch.tensor(0.0)
    assert actor(pts, state, lam)[0].shape == (3, 4)
    assert critic(pts, state, torch.zeros(3, 2), lam).shape == (2, 3)


@pytest.mark.parametrize("variant", sorted(VARIANT_CHANNELS))
def test_shapes(variant):
    actor, critic = Actor(CFG, variant), Critic(CFG, variant)
    pts, state, lam = _points(6, variant), torch.randn(6, STATE_DIM), torch.tensor(0.0)
    logits, loc, scale = actor(pts, state, lam)
    assert logits.shape == (6, 4) and loc.shape == (6, 4, 2) and scale.shape == (6, 4, 2)
    assert (scale > 0).all()
    assert critic(pts, state, torch.rand(6, 2) * 2 - 1, lam).shape == (2, 6)


def _mixture(seed=0):
    g = torch.Generator().manual_seed(seed)
    logits = torch.randn(1, 4, generator=g)
    loc = torch.rand(1, 4, 2, generator=g) * 2 - 1
    scale = 0.35 + 0.5 * torch.rand(1, 4, 2, generator=g)
    return TanhGaussianMixture(logits.double(), loc.double(), scale.double())


def _grid(n):
    edges = torch.linspace(-1, 1, n + 1, dtype=torch.float64)
    mids = (edges[1:] + edges[:-1]) / 2
    a = torch.stack(torch.meshgrid(mids, mids, indexing="ij"), -1)
    return a, (2.0 / n) ** 2


def test_mixture_density_integrates_to_one_in_the_squashed_square():
    dist = _mixture()
    a, cell = _grid(800)
    density = dist.log_prob(a.reshape(-1, 1, 2)).exp()
    assert density.sum().item() * cell == pytest.approx(1.0, abs=2e-3)


def test_mixture_samples_match_the_density_histogram():
    dist = _mixture(1)
    torch.manual_seed(0)
    samples, log_prob = dist.rsample_and_log_prob((200_000,))
    samples = samples.reshape(-1, 2)
    # The returned log-probability is the density of the returned action.
    torch.testing.assert_close(
        log_prob.reshape(-1)[:1000], dist.log_prob(samples[:1000].reshape(-1, 1, 2)).reshape(-1)
    )
    bins = 10
    counts = (
        np.histogram2d(
            samples[:, 0].numpy(), samples[:, 1].numpy(), bins=bins, range=[[-1, 1], [-1, 1]]
        )[0]
        / samples.shape[0]
    )
    a, cell = _grid(400)
    dens = (dist.log_prob(a.reshape(-1, 1, 2)).exp() * cell).reshape(400, 400)
    expected = dens.reshape(bins, 40, bins, 40).sum((1, 3)).numpy()
    assert np.abs(counts - expected).max() < 4e-3


def test_mixture_reparameterises_through_the_selected_component():
    logits = torch.tensor([[-20.0, -20.0, 20.0, -20.0]])
    loc = torch.zeros(1, 4, 2, requires_grad=True)
    scale = torch.full((1, 4, 2), 0.5, requires_grad=True)
    action, _ = TanhGaussianMixture(logits, loc, scale).rsample_and_log_prob()
    (grad_loc,) = torch.autograd.grad(action.sum(), loc)
    assert grad_loc[0, [0, 1, 3]].abs().max() == 0
    torch.testing.assert_close(grad_loc[0, 2], 1 - action[0].detach() ** 2)


def test_deterministic_action_is_squashed_mean_of_top_component():
    logits = torch.tensor([[0.1, 2.0, -1.0, 1.9]])
    loc = torch.tensor([[[0.0, 0.0], [0.5, -3.0], [1.0, 1.0], [2.0, 2.0]]])
    expected = torch.tanh(torch.tensor([[0.5, -3.0]]))
    torch.testing.assert_close(mixture_mode(logits, loc), expected)
    torch.testing.assert_close(
        TanhGaussianMixture(logits, loc, torch.ones(1, 4, 2)).deterministic_sample, expected
    )
