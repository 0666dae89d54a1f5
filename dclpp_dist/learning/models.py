"""Networks of §III-D: reciprocal encodings (eqs. 5, 9), motion fusion (eqs. 7, 8), PointNet
encoder, Gaussian-mixture actor, twin-Q critic with one shared encoder.

Inputs are the raw variant features of `observation.py`: `points` (B, N, C) with columns
E3 [cos, sin, r], B0/B0-Prec [cos, sin, delta], F1 [cos, sin, delta, g],
G2 [cos, sin, delta, c, 1 - delta_min, c (1 - t_e)]; `state` (B, 8) of eq. (2); `action` (B, 2)
in [-1, 1]. The motion warm-up factor lambda is an input tensor (0-d or (B, 1)), never learned.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dclpp_dist.config import STATE_DIM, VARIANT_CHANNELS, ModelConfig

ACTION_DIM = 2
EPS = 1e-8
"""Lower clip epsilon of the reciprocal encoding, eq. (5): the paper's value (the `paper-exact`
profile). Runs take theirs from `ModelConfig.reciprocal_floor_m`, 0.01 m by default."""


def reciprocal_clip(d: Tensor, alpha: Tensor, eps: float = EPS) -> Tensor:
    """phi_alpha(d) = 1 / max(d + alpha, eps), eq. (5); the clip passes gradients straight through."""
    x = d + alpha
    # Straight-through: the forward value is clipped, the derivative is that of d + alpha.
    x = x + (x.clamp_min(eps) - x).detach()
    return x.reciprocal()


class ReciprocalEncoding(nn.Module):
    """Eq. (5) with a learnable scalar offset alpha (initialised to 0) [m].

    `floor_m` is eq. (5)'s epsilon: the paper's 1e-8 here. A floor of 1e-8 lets a single
    return inside the footprint (d + alpha <= 0) give phi = 1e8 and d phi / d alpha = -1e16; a
    physical floor such as 0.01 m (the config default) bounds both.
    """

    def __init__(self, floor_m: float = EPS) -> None:
        super().__init__()
        if not floor_m > 0:
            raise ValueError(f"floor_m must be > 0, got {floor_m}")
        self.floor_m = float(floor_m)
        self.alpha = nn.Parameter(torch.zeros(()))

    def forward(self, d: Tensor) -> Tensor:
        return reciprocal_clip(d, self.alpha, self.floor_m)

    def clipped(self, d: Tensor) -> Tensor:
        """Boolean mask of the inputs whose d + alpha the floor clips."""
        return (d + self.alpha.detach()) <= self.floor_m


def _softplus_inverse(y: float) -> float:
    return math.log(math.expm1(y))


class PowerReciprocalEncoding(nn.Module):
    """Eq. (9): (beta + 0.5)^(p - 1) / (d + beta)^p with beta > 0.1 and 1 < p < 2 by construction.

    beta = 0.1 + 1e-6 + softplus(u) and p = 1 + s, s = 1e-6 + (1 - 2e-6) sigmoid(w), so the strict
    bounds hold in float32 for any u, w; initialised to beta = 0.5, p = 1.1.
    """

    BETA_MIN = 0.1
    MARGIN = 1e-6

    def __init__(self, beta_init: float = 0.5, p_init: float = 1.1) -> None:
        super().__init__()
        m = self.MARGIN
        s = (p_init - 1.0 - m) / (1.0 - 2 * m)
        self.beta_raw = nn.Parameter(torch.tensor(_softplus_inverse(beta_init - self.BETA_MIN - m)))
        self.p_raw = nn.Parameter(torch.tensor(math.log(s / (1.0 - s))))

    @property
    def beta(self) -> Tensor:
        return self.BETA_MIN + self.MARGIN + F.softplus(self.beta_raw)

    @property
    def p(self) -> Tensor:
        return 1.0 + self.MARGIN + (1.0 - 2 * self.MARGIN) * torch.sigmoid(self.p_raw)

    def forward(self, d: Tensor) -> Tensor:
        beta, p = self.beta, self.p
        return torch.exp((p - 1.0) * torch.log(beta + 0.5) - p * torch.log(d + beta))


def _lambda_for_points(motion_lambda: Tensor) -> Tensor:
    """lambda as a scalar or (B, 1, 1) so that it broadcasts over (B, N, ...)."""
    return motion_lambda if motion_lambda.dim() == 0 else motion_lambda.reshape(-1, 1, 1)


class _MaxPoolLinear(torch.autograd.Function):
    """max_n (h @ W.T)[:, n] + b with a backward pass over the B*M selected rows only."""

    generate_vmap_rule = True

    @staticmethod
    def forward(h: Tensor, weight: Tensor, bias: Tensor) -> tuple[Tensor, Tensor]:
        # max_pool1d with indices is much faster on CPU than torch.max over a middle dim.
        values, idx = F.max_pool1d(
            torch.matmul(h, weight.t()).transpose(-1, -2), h.shape[-2], return_indices=True
        )
        return values.squeeze(-1) + bias, idx.squeeze(-1)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        h, weight, _ = inputs
        ctx.save_for_backward(h, weight, output[1])
        ctx.mark_non_differentiable(output[1])

    @staticmethod
    def backward(ctx, grad: Tensor, _grad_idx: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        h, weight, idx = ctx.saved_tensors
        b, n, k = h.shape
        rows = (idx + torch.arange(b, device=idx.device).unsqueeze(1) * n).reshape(-1)  # (B*M,)
        flat_h = h.reshape(b * n, k)
        selected = flat_h.index_select(0, rows).view(b, -1, k)  # (B, M, K)
        grad_weight = torch.bmm(grad.t().unsqueeze(1), selected.transpose(0, 1)).squeeze(1)
        contrib = (grad.unsqueeze(-1) * weight).reshape(-1, k)
        grad_h = torch.zeros_like(flat_h).index_add_(0, rows, contrib).view(b, n, k)
        return grad_h, grad_weight, grad.sum(0)


def max_pool_linear(h: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
    """max over points of `h @ weight.T + bias`: (B, N, K) -> (B, M).

    Equal in value and gradient to the dense form (ties go to the first point, as torch.max),
    but the backward pass reads only the arg-max row of each channel: a (B, M, K) gather and
    scatter instead of two (B*N, M, K) products.
    """
    if not (
        torch.is_grad_enabled() and (h.requires_grad or weight.requires_grad or bias.requires_grad)
    ):
        return torch.matmul(h, weight.t()).amax(-2) + bias
    return _MaxPoolLinear.apply(h, weight, bias)[0]


class PointEncoder(nn.Module):
    """Variant features -> shared point layers -> max pool: (B, N, C) -> (B, channels[-1]).

    `point_layer="linear"` applies nn.Linear on (B, N, C) with the sparse max-pool backward;
    `"conv1d"` is the plain Conv1d form (the naive benchmark baseline); both compute the same map.
    """

    def __init__(
        self,
        variant: str,
        channels: tuple[int, ...] = (32, 64, 128),
        point_layer: str = "linear",
        reciprocal_floor_m: float = EPS,
    ) -> None:
        super().__init__()
        if variant not in VARIANT_CHANNELS:
            raise ValueError(f"unknown variant {variant!r}")
        if point_layer not in ("linear", "conv1d"):
            raise ValueError(f"point_layer must be 'linear' or 'conv1d', got {point_layer!r}")
        self.variant = variant
        self.in_channels = VARIANT_CHANNELS[variant]
        self.point_layer = point_layer
        self.out_dim = channels[-1]
        self.encoding = (
            PowerReciprocalEncoding()
            if variant == "b0_prec"
            else ReciprocalEncoding(reciprocal_floor_m)
        )
        widths = (3, *channels)
        if point_layer == "linear":
            self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
        else:
            self.layers = nn.ModuleList(nn.Conv1d(a, b, 1) for a, b in zip(widths[:-1], widths[1:]))
        # G2: the triplet of eq. (8) goes through its own linear point layer into the first layer.
        self.motion = nn.Linear(3, channels[0]) if variant == "g2" else None

    def point_features(self, points: Tensor, motion_lambda: Tensor) -> Tensor:
        """(B, N, 3) current features [cos, sin, encoded distance] (F1: q of eq. 7)."""
        enc = self.encoding(points[..., 2])
        if self.variant == "f1":
            enc = enc * (1.0 + _lambda_for_points(motion_lambda).squeeze(-1) * points[..., 3])
        return torch.cat([points[..., :2], enc.unsqueeze(-1)], dim=-1)

    def forward(self, points: Tensor, motion_lambda: Tensor) -> Tensor:
        z = self.point_features(points, motion_lambda)
        if self.point_layer == "conv1d":
            return self._forward_conv(z, points, motion_lambda)
        first = self.layers[0]
        if len(self.layers) == 1 and self.motion is None:
            return torch.relu(max_pool_linear(z, first.weight, first.bias))
        h = first(z)
        if self.motion is not None:
            h = h + _lambda_for_points(motion_lambda) * self.motion(points[..., 3:6])
        if len(self.layers) == 1:
            # The motion term joins the only layer's output, so that layer cannot fuse the pool.
            return torch.relu(h).amax(-2)
        for layer in self.layers[1:-1]:
            h = layer(torch.relu(h))
        last = self.layers[-1]
        # relu(max(x)) == max(relu(x)): the last activation is applied after pooling.
        return torch.relu(max_pool_linear(torch.relu(h), last.weight, last.bias))

    def _forward_conv(self, z: Tensor, points: Tensor, motion_lambda: Tensor) -> Tensor:
        h = self.layers[0](z.transpose(1, 2))
        if self.motion is not None:
            m = self.motion(points[..., 3:6]) * _lambda_for_points(motion_lambda)
            h = h + m.transpose(1, 2)
        for layer in self.layers[1:]:
            h = layer(torch.relu(h))
        return torch.relu(h).amax(-1)


def mlp(in_dim: int, width: int, n_layers: int) -> nn.Sequential:
    """`n_layers` fully connected ReLU layers of `width`."""
    layers: list[nn.Module] = []
    for i in range(n_layers):
        layers += [nn.Linear(in_dim if i == 0 else width, width), nn.ReLU()]
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """Gaussian-mixture policy: (points, state, lambda) -> (logits (B,K), loc (B,K,2), scale (B,K,2)).

    The action is tanh(u), u drawn from the mixture (see `TanhGaussianMixture`).
    """

    def __init__(self, cfg: ModelConfig, variant: str, point_layer: str = "linear") -> None:
        super().__init__()
        self.n_components = cfg.n_mixture_components
        self.log_std_min = cfg.log_std_min
        self.log_std_max = cfg.log_std_max
        self.encoder = PointEncoder(
            variant, cfg.encoder_channels, point_layer, cfg.reciprocal_floor_m
        )
        self.trunk = mlp(self.encoder.out_dim + STATE_DIM, cfg.hidden_width, cfg.n_hidden_layers)
        self.head = nn.Linear(cfg.hidden_width, self.n_components * (1 + 2 * ACTION_DIM))

    def forward(
        self, points: Tensor, state: Tensor, motion_lambda: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        x = torch.cat([self.encoder(points, motion_lambda), state], dim=-1)
        out = self.head(self.trunk(x))
        k, d = self.n_components, ACTION_DIM
        logits = out[..., :k]
        loc = out[..., k : k + k * d].unflatten(-1, (k, d))
        log_std = (
            out[..., k + k * d :].unflatten(-1, (k, d)).clamp(self.log_std_min, self.log_std_max)
        )
        return logits, loc, log_std.exp()


class TwinLinear(nn.Module):
    """Two independent linear layers evaluated as one batched product: (2, B, in) -> (2, B, out).

    Weights are stacked in nn.Linear's layout (2, out, in) and initialised like nn.Linear.
    `detach_params=True` evaluates with detached weights (actor loss: no critic gradients).
    """

    def __init__(self, in_dim: int, out_dim: int, n: int = 2) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)
        self.weight = nn.Parameter(torch.empty(n, out_dim, in_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n, 1, out_dim).uniform_(-bound, bound))

    def forward(self, x: Tensor, detach_params: bool = False) -> Tensor:
        w, b = (
            (self.weight.detach(), self.bias.detach())
            if detach_params
            else (self.weight, self.bias)
        )
        return torch.baddbmm(b, x, w.transpose(1, 2))


class TwinQHeads(nn.Module):
    """The two Q heads: features (B, F) shared or (2, B, F) per head, action (B, 2) -> Q (2, B)."""

    def __init__(self, in_dim: int, width: int, n_layers: int) -> None:
        super().__init__()
        dims = [in_dim + ACTION_DIM] + [width] * n_layers
        self.hidden = nn.ModuleList(TwinLinear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.out = TwinLinear(width, 1)

    def forward(self, features: Tensor, action: Tensor, detach_params: bool = False) -> Tensor:
        if features.dim() == 2:
            x = torch.cat([features, action], dim=-1).expand(2, -1, -1)
        else:
            x = torch.cat([features, action.expand(2, -1, -1)], dim=-1)
        for layer in self.hidden:
            x = torch.relu(layer(x, detach_params))
        return self.out(x, detach_params).squeeze(-1)


class Critic(nn.Module):
    """Twin Q critic: `features(points, state, lambda)` once, then `q(features, action)` -> (2, B).

    `shared_encoder=True` (the default, as in the original DCLP code) feeds one encoder's features
    to both heads; `False` gives each head its own encoder (features (2, B, F)), the textbook form.
    """

    def __init__(
        self,
        cfg: ModelConfig,
        variant: str,
        shared_encoder: bool = True,
        point_layer: str = "linear",
    ) -> None:
        super().__init__()
        self.shared_encoder = shared_encoder
        n = 1 if shared_encoder else 2
        self.encoders = nn.ModuleList(
            PointEncoder(variant, cfg.encoder_channels, point_layer, cfg.reciprocal_floor_m)
            for _ in range(n)
        )
        feat_dim = self.encoders[0].out_dim + STATE_DIM
        self.heads = TwinQHeads(feat_dim, cfg.hidden_width, cfg.n_hidden_layers)

    def features(self, points: Tensor, state: Tensor, motion_lambda: Tensor) -> Tensor:
        feats = [torch.cat([enc(points, motion_lambda), state], dim=-1) for enc in self.encoders]
        return feats[0] if self.shared_encoder else torch.stack(feats)

    def q(self, features: Tensor, action: Tensor, detach_params: bool = False) -> Tensor:
        return self.heads(features, action, detach_params)

    def forward(
        self, points: Tensor, state: Tensor, action: Tensor, motion_lambda: Tensor
    ) -> Tensor:
        """(2, B) action values."""
        return self.q(self.features(points, state, motion_lambda), action)


class QNetwork(nn.Module):
    """One Q estimate with its own encoder: (points, state, action, lambda) -> (B, 1).

    The naive baseline: TorchRL's SACLoss replicates it once per Q estimate.
    """

    def __init__(self, cfg: ModelConfig, variant: str, point_layer: str = "conv1d") -> None:
        super().__init__()
        self.encoder = PointEncoder(
            variant, cfg.encoder_channels, point_layer, cfg.reciprocal_floor_m
        )
        self.trunk = mlp(
            self.encoder.out_dim + STATE_DIM + ACTION_DIM, cfg.hidden_width, cfg.n_hidden_layers
        )
        self.out = nn.Linear(cfg.hidden_width, 1)

    def forward(
        self, points: Tensor, state: Tensor, action: Tensor, motion_lambda: Tensor
    ) -> Tensor:
        x = torch.cat([self.encoder(points, motion_lambda), state, action], dim=-1)
        return self.out(self.trunk(x))


def mixture_log_prob(logits: Tensor, loc: Tensor, scale: Tensor, u: Tensor) -> Tensor:
    """log density of a = tanh(u) under the squashed mixture, from the pre-squash u (..., D).

    log p(a) = logsumexp_k [log w_k + log N(u; loc_k, scale_k)] - sum_d log(1 - tanh(u_d)^2).
    """
    z = (u.unsqueeze(-2) - loc) / scale
    comp = (-0.5 * z.pow(2) - scale.log() - 0.5 * math.log(2 * math.pi)).sum(-1)
    log_mix = torch.logsumexp(torch.log_softmax(logits, -1) + comp, -1)
    # log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), stable for large |u|.
    log_det = (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1)
    return log_mix - log_det


def mixture_sample(
    logits: Tensor, loc: Tensor, scale: Tensor, uniform: Tensor, normal: Tensor
) -> Tensor:
    """Pre-squash draw u (..., D) from given noise: uniform (..., K) in (0, 1), normal (..., D).

    The component is chosen by Gumbel-max (no host sync, no gradient); u is reparameterised
    through the chosen component's loc and scale.
    """
    gumbel = -torch.log(-torch.log(uniform))
    k = torch.argmax(logits.detach() + gumbel, dim=-1, keepdim=True)
    idx = k.unsqueeze(-1).expand(*k.shape, loc.shape[-1])
    loc_k = torch.gather(loc.expand(*k.shape[:-1], *loc.shape[-2:]), -2, idx).squeeze(-2)
    scale_k = torch.gather(scale.expand(*k.shape[:-1], *scale.shape[-2:]), -2, idx).squeeze(-2)
    return loc_k + scale_k * normal


def mixture_mode(logits: Tensor, loc: Tensor) -> Tensor:
    """Deterministic action: tanh of the mean of the highest-logit component, (..., D)."""
    k = logits.argmax(-1, keepdim=True)
    return torch.tanh(
        torch.gather(loc, -2, k.unsqueeze(-1).expand(*k.shape, loc.shape[-1])).squeeze(-2)
    )


class TanhGaussianMixture(torch.distributions.Distribution):
    """tanh-squashed K-component diagonal Gaussian mixture over a D-dim action in (-1, 1)^D.

    `rsample_and_log_prob` (used by TorchRL's SACLoss) scores the draw from its pre-squash value,
    so saturated actions keep a finite, exact log-density.
    """

    arg_constraints: dict = {}
    has_rsample = True

    def __init__(self, logits: Tensor, loc: Tensor, scale: Tensor, validate_args=None) -> None:
        self.logits, self.loc, self.scale = logits, loc, scale
        super().__init__(
            batch_shape=logits.shape[:-1], event_shape=loc.shape[-1:], validate_args=False
        )

    @property
    def support(self):
        return torch.distributions.constraints.independent(
            torch.distributions.constraints.interval(-1.0, 1.0), 1
        )

    def _noise(self, sample_shape: torch.Size) -> tuple[Tensor, Tensor]:
        shape = torch.Size(sample_shape) + self.batch_shape
        k, d = self.logits.shape[-1], self.loc.shape[-1]
        uniform = torch.rand(*shape, k, device=self.logits.device, dtype=self.logits.dtype)
        uniform = uniform.clamp(torch.finfo(uniform.dtype).tiny, 1.0 - 1e-7)
        normal = torch.randn(*shape, d, device=self.loc.device, dtype=self.loc.dtype)
        return uniform, normal

    def rsample_and_log_prob(self, sample_shape=torch.Size()) -> tuple[Tensor, Tensor]:
        u = mixture_sample(self.logits, self.loc, self.scale, *self._noise(sample_shape))
        return torch.tanh(u), mixture_log_prob(self.logits, self.loc, self.scale, u)

    def rsample(self, sample_shape=torch.Size()) -> Tensor:
        return self.rsample_and_log_prob(sample_shape)[0]

    def sample(self, sample_shape=torch.Size()) -> Tensor:
        with torch.no_grad():
            return self.rsample(sample_shape)

    def log_prob(self, value: Tensor) -> Tensor:
        bound = 1.0 - 1e-6
        return mixture_log_prob(
            self.logits, self.loc, self.scale, torch.atanh(value.clamp(-bound, bound))
        )

    @property
    def mode(self) -> Tensor:
        return mixture_mode(self.logits, self.loc)

    @property
    def deterministic_sample(self) -> Tensor:
        return self.mode
