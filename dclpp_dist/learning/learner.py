"""SAC update rule of §IV-A (no transport, no processes): `Learner.step(batch)` does one update.

The loss is TorchRL's SACLoss (v2, fixed entropy coefficient) with the DCLP critic: one critic
encoder feeds both Q heads, and each update computes every encoder output once (current critic
features serve the critic loss and, detached, the actor loss). `DCLPSACLoss` is tested against
plain `SACLoss` on an unshared critic; `make_naive_loss` builds that plain form (the baseline).

    learner = Learner(cfg.model, cfg.sac, "b0")
    metrics = learner.step(replay.sample())     # {"loss_qvalue": ..., "motion_lambda": ...}
    weights = learner.policy_weights()          # PolicyWeights(version, motion_lambda, arrays)
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import SACLoss, SoftUpdate
from torchrl.objectives.utils import ValueEstimators, distance_loss

from dclpp_dist.config import STATE_DIM, VARIANT_CHANNELS, ModelConfig, SACConfig
from dclpp_dist.learning.graph_capture import (
    GRAPH_WARMUP_CALLS,
    CudaGraphCapture,
    GraphCapture,
    GraphedUpdate,
)
from dclpp_dist.learning.models import ACTION_DIM, Actor, Critic, TanhGaussianMixture
from dclpp_dist.learning.static_batch import StaticBatch

STATE_FORMAT = "dclpp-learner/1"
COMPILE_WARMUP_UPDATES = 3
"""Updates torch.compile takes to settle (the first compiles; a guard may recompile once more)."""
OBS_KEYS = ("points", "state", "motion_lambda")
"""Inputs of the networks in TensorDict form (the naive SACLoss path reads lambda from the batch)."""


def motion_lambda_at(updates: int, warmup_updates: int) -> float:
    """Motion factor lambda after `updates` SAC updates: linear 0 -> 1 over `warmup_updates` (§III-C)."""
    if warmup_updates <= 0:
        return 1.0
    return min(1.0, max(0, updates) / warmup_updates)


def make_actor_module(actor: Actor) -> ProbabilisticActor:
    """`actor` as a TorchRL ProbabilisticActor reading `OBS_KEYS`, writing "action" in [-1, 1]^2."""
    module = TensorDictModule(actor, in_keys=list(OBS_KEYS), out_keys=["logits", "loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["logits", "loc", "scale"],
        out_keys=["action"],
        distribution_class=TanhGaussianMixture,
        return_log_prob=False,
        spec=Bounded(-1.0, 1.0, shape=(ACTION_DIM,)),
    )


def _sac_kwargs(sac_cfg: SACConfig) -> dict:
    return dict(
        fixed_alpha=True,
        alpha_init=sac_cfg.entropy_coef,
        target_entropy=-float(ACTION_DIM),
        loss_function="l2",
        delay_actor=False,
        delay_qvalue=True,
    )


def make_naive_loss(actor: Actor, qvalue: torch.nn.Module, sac_cfg: SACConfig) -> SACLoss:
    """Plain TorchRL SACLoss over a single-Q network `qvalue` (copied per Q estimate).

    The batch must carry "motion_lambda" and ("next", "motion_lambda") of shape (B, 1).
    """
    q_module = TensorDictModule(
        qvalue,
        in_keys=["points", "state", "action", "motion_lambda"],
        out_keys=["state_action_value"],
    )
    loss = SACLoss(make_actor_module(actor), q_module, num_qvalue_nets=2, **_sac_kwargs(sac_cfg))
    loss.make_value_estimator(ValueEstimators.TD0, gamma=sac_cfg.gamma)
    return loss


class DCLPSACLoss(SACLoss):
    """SACLoss (v2) whose critic computes features once for both Q heads.

    Same keys, outputs and formulas as SACLoss: target r + gamma (1 - terminated)
    min_i(Q'_i(s', a') - alpha log pi(a'|s')), a' ~ pi(s') (so truncation bootstraps), Q loss
    summed over the two heads, actor loss alpha log pi(a|s) - min_i Q_i(s, a) with the critic
    detached. Random numbers are drawn in SACLoss's order. Lambda is the buffer `motion_lambda`.
    """

    def __init__(self, actor: Actor, critic: Critic, sac_cfg: SACConfig) -> None:
        critic_module = TensorDictModule(
            critic,
            in_keys=["points", "state", "action", "motion_lambda"],
            out_keys=["state_action_value"],
        )
        super().__init__(
            make_actor_module(actor), critic_module, num_qvalue_nets=1, **_sac_kwargs(sac_cfg)
        )
        # SACLoss stacks one parameter copy per Q estimate; this critic holds both heads itself.
        self.convert_to_functional(critic_module, "qvalue_network", create_target_params=True)
        self.make_value_estimator(ValueEstimators.TD0, gamma=sac_cfg.gamma)
        self.__dict__["actor"] = actor
        self.__dict__["critic"] = critic
        # A critic copy bound for good to the target parameters, which SoftUpdate lerps in place.
        target = copy.deepcopy(critic).requires_grad_(False)
        self._modules["target_qvalue_network_params"]["module"].to_module(target)
        self.__dict__["target_critic"] = target
        self.register_buffer("motion_lambda", torch.zeros((), device=self.log_alpha.device))

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        actor, critic, lam = self.actor, self.critic, self.motion_lambda
        alpha = self._alpha
        nxt = tensordict.get("next")
        weights = self._maybe_get_priority_weight(tensordict)

        with torch.no_grad():
            next_dist = TanhGaussianMixture(*actor(nxt.get("points"), nxt.get("state"), lam))
            next_action, next_log_prob = next_dist.rsample_and_log_prob()
            q_next = self.target_critic(nxt.get("points"), nxt.get("state"), next_action, lam)
            next_value = (q_next - alpha * next_log_prob).min(0)[0]
            target = self.value_estimator.value_estimate(
                tensordict, next_value=next_value.unsqueeze(-1)
            ).squeeze(-1)

        features = critic.features(tensordict.get("points"), tensordict.get("state"), lam)
        q_pred = critic.q(features, tensordict.get("action"))
        loss_qvalue = distance_loss(
            q_pred, target.expand_as(q_pred), loss_function=self.loss_function
        ).sum(0)
        loss_qvalue = self._reduce_loss(loss_qvalue, tensordict=tensordict, weights=weights)
        td_error = (q_pred - target).abs().detach().max(0)[0]

        dist = TanhGaussianMixture(*actor(tensordict.get("points"), tensordict.get("state"), lam))
        action, log_prob = dist.rsample_and_log_prob()
        q_actor = critic.q(features.detach(), action, detach_params=True).min(0)[0]
        loss_actor = self._reduce_loss(
            alpha * log_prob - q_actor, tensordict=tensordict, weights=weights
        )
        log_prob = log_prob.detach()
        loss_alpha = self._reduce_loss(
            self._alpha_loss(log_prob), tensordict=tensordict, weights=weights
        )
        tensordict.set(self.tensor_keys.priority, td_error)
        q_mean = q_pred.detach().mean(-1)
        return TensorDict(
            {
                "loss_actor": loss_actor,
                "loss_qvalue": loss_qvalue,
                "loss_alpha": loss_alpha,
                "alpha": alpha,
                "entropy": -log_prob.mean(),
                "q1_mean": q_mean[0],
                "q2_mean": q_mean[1],
                "target_mean": target.mean(),
            },
            batch_size=[],
        )


@dataclass(frozen=True)
class PolicyWeights:
    """What an actor needs to act: float32 CPU copies of the actor's parameters and buffers."""

    version: int
    motion_lambda: float
    arrays: dict[str, np.ndarray]


METRIC_KEYS = (
    "loss_actor",
    "loss_qvalue",
    "q1_mean",
    "q2_mean",
    "target_mean",
    "entropy",
    "alpha",
    "reward_mean",
    "expert_fraction",
)


def _encoding_metrics(prefix: str, encoder) -> dict[str, torch.Tensor]:
    enc = encoder.encoding
    if hasattr(enc, "alpha"):
        return {f"{prefix}_alpha": enc.alpha}
    return {f"{prefix}_beta": enc.beta, f"{prefix}_p": enc.p}


def _encoding_input_metrics(prefix: str, encoder, d: torch.Tensor) -> dict[str, torch.Tensor]:
    """Largest encoded value phi of the batch's distances `d`, and the fraction the floor clips.

    Both encodings decrease in d, so phi's largest value is phi(min d).
    """
    enc = encoder.encoding
    out = {f"{prefix}_phi_max": enc(d.min()).detach()}
    if hasattr(enc, "clipped"):
        out[f"{prefix}_clip_fraction"] = enc.clipped(d).float().mean()
    return out


def _grad_norm(module: torch.nn.Module) -> torch.Tensor:
    grads = [p.grad for p in module.parameters() if p.grad is not None]
    return torch.nn.utils.get_total_norm(grads) if grads else torch.zeros(())


WINDOW_MAX_SUFFIXES = ("_phi_max", "grad_norm_actor", "grad_norm_critic")
"""Metrics reported as their largest value since the previous read (a window of updates)."""
WINDOW_MEAN_SUFFIXES = ("_clip_fraction",)
"""Metrics reported as their mean since the previous read."""


class Learner:
    """DCLP++ SAC learner: actor, shared-encoder critic, target critic, Adam, lambda schedule.

    `step(batch)` updates once and returns float metrics (one host sync); `update(batch)` does the
    same without syncing (read `last_metrics()` only every N updates). Every tensor lives on
    `device`. `sac_cfg.cudagraphs` on CUDA captures the update (`GraphedUpdate`); `capture` swaps
    in another `GraphCapture` (tests drive the graph path on a CPU with a fake one).
    """

    def __init__(
        self,
        model_cfg: ModelConfig,
        sac_cfg: SACConfig,
        variant: str,
        device: str | torch.device = "cpu",
        *,
        capture: GraphCapture | None = None,
    ) -> None:
        if variant not in VARIANT_CHANNELS:
            raise ValueError(f"unknown variant {variant!r}")
        self.model_cfg, self.sac_cfg, self.variant = model_cfg, sac_cfg, variant
        self.device = torch.device(device)
        if self.device.type == "cuda" and self.device.index is None:
            self.device = torch.device("cuda", torch.cuda.current_device())
        self.actor = Actor(model_cfg, variant).to(self.device)
        self.critic = Critic(model_cfg, variant).to(self.device)
        self.loss = DCLPSACLoss(self.actor, self.critic, sac_cfg)
        self.target_updater = SoftUpdate(self.loss, tau=sac_cfg.tau)
        cudagraphs = sac_cfg.cudagraphs and self.device.type == "cuda"
        # Fused Adam is ~3x faster on CPU too; CUDA graph capture needs capturable (as TorchRL's SOTA).
        opt_kw = dict(capturable=True) if cudagraphs else dict(fused=True)
        self.actor_optim = torch.optim.Adam(self.actor.parameters(), lr=sac_cfg.actor_lr, **opt_kw)
        self.critic_optim = torch.optim.Adam(
            self.critic.parameters(), lr=sac_cfg.critic_lr, **opt_kw
        )
        self.updates = 0
        self.version = 0
        self._published_updates = 0
        self._last_metrics: TensorDictBase | None = None
        self._window_max: dict[str, torch.Tensor] = {}
        self._window_sum: dict[str, torch.Tensor] = {}
        self._window_n = 0
        self.before_capture: Callable[[], None] = lambda: None
        """Called right before the CUDA graph capture (wiring drains the replay's prefetch here)."""
        update = self._update
        if sac_cfg.compile:
            update = torch.compile(update)
        self._static: StaticBatch | None = None
        self._graphed: GraphedUpdate | None = None
        if capture is None and cudagraphs:
            capture = CudaGraphCapture(self.device)
        if capture is not None:
            self._graphed = GraphedUpdate(
                update,
                capture,
                GRAPH_WARMUP_CALLS,
                self.device,
                before_capture=lambda: self.before_capture(),
            )
        self._update_fn = update

    @property
    def warmup_updates(self) -> int:
        """Updates until compilation and graph capture are behind (none of them is steady-state)."""
        if self._graphed is not None:
            return self._graphed.warmup_calls + 1
        return COMPILE_WARMUP_UPDATES if self.sac_cfg.compile else 0

    @property
    def captured(self) -> bool:
        """True once the update runs as a CUDA graph replay."""
        return self._graphed is not None and self._graphed.captured

    @property
    def motion_lambda(self) -> float:
        """Lambda the next update uses (and the published policy acts with)."""
        return motion_lambda_at(self.updates, self.model_cfg.motion_warmup_updates)

    def _check_batch(self, batch: TensorDictBase) -> None:
        c = VARIANT_CHANNELS[self.variant]
        for prefix in ((), ("next",)):
            points = batch.get((*prefix, "points"))
            if points.dim() != 3 or points.shape[-1] != c:
                raise ValueError(
                    f"{self.variant}: expected {prefix + ('points',)} of shape "
                    f"(B, N, {c}), got {tuple(points.shape)}"
                )
            if batch.get((*prefix, "state")).shape[-1] != STATE_DIM:
                raise ValueError(f"expected {prefix + ('state',)} of shape (B, {STATE_DIM})")

    def _update(self, batch: TensorDictBase) -> TensorDict:
        with torch.no_grad():
            # What the encodings see in this update, before the step moves alpha. Channel 2 is
            # the distance (range or clearance) of every variant, current and next points.
            d = torch.cat([batch.get("points")[..., 2], batch.get(("next", "points"))[..., 2]])
            inputs = {
                name: value
                for prefix, encoder in self._encoders()
                for name, value in _encoding_input_metrics(prefix, encoder, d).items()
            }
        out = self.loss(batch)
        self.actor_optim.zero_grad(set_to_none=True)
        self.critic_optim.zero_grad(set_to_none=True)
        # The two losses touch disjoint parameters (next actions and the actor loss's critic are
        # detached), so one backward fills both optimisers' gradients.
        (out["loss_actor"] + out["loss_qvalue"]).backward()
        # Logged before any clipping: the norm the loss asked for.
        grad_norms = {
            "grad_norm_actor": _grad_norm(self.actor),
            "grad_norm_critic": _grad_norm(self.critic),
        }
        if self.sac_cfg.critic_max_grad_norm > 0:
            # Scales the critic gradient as a whole; its Adam state then never sees the raw
            # 1e16-1e19 gradients that froze faithful B0's alpha.
            torch.nn.utils.clip_grads_with_norm_(
                self.critic.parameters(),
                self.sac_cfg.critic_max_grad_norm,
                grad_norms["grad_norm_critic"],
            )
        self.critic_optim.step()
        self.actor_optim.step()
        self.target_updater.step()
        metrics = out.select(*METRIC_KEYS[:7]).detach()
        metrics["reward_mean"] = batch.get(("next", "reward")).mean()
        version = batch.get("policy_version", None)
        if version is not None:
            metrics["expert_fraction"] = (version < 0).float().mean()
        for name, value in {**grad_norms, **inputs}.items():
            metrics[name] = value
        for prefix, encoder in self._encoders():
            for name, value in _encoding_metrics(prefix, encoder).items():
                metrics[name] = value.detach().clone()
        return metrics

    def _encoders(self) -> list[tuple[str, torch.nn.Module]]:
        """(metric prefix, encoder) of every point encoder: actor, critic (critic1 if unshared)."""
        named = [("actor", self.actor.encoder)]
        for i, enc in enumerate(self.critic.encoders):
            named.append(("critic" if i == 0 else f"critic{i}", enc))
        return named

    def _accumulate_window(self, metrics: TensorDictBase) -> None:
        # On-device running max / sum: no host sync per update.
        for key in metrics.keys():
            value = metrics.get(key)
            if key.endswith(WINDOW_MAX_SUFFIXES):
                # Clone the first value: a graph replay overwrites its static outputs in place.
                prev = self._window_max.get(key)
                self._window_max[key] = (
                    value.clone() if prev is None else torch.maximum(prev, value)
                )
            elif key.endswith(WINDOW_MEAN_SUFFIXES):
                prev = self._window_sum.get(key)
                self._window_sum[key] = value.clone() if prev is None else prev + value
        self._window_n += 1

    def nonfinite_problem(self) -> str | None:
        """One line naming the first non-finite loss, parameter, gradient or optimiser state.

        None when everything is finite. One host sync; the details are searched only on failure.
        """
        groups: list[tuple[str, str, torch.Tensor]] = []
        if self._last_metrics is not None:
            for key in ("loss_actor", "loss_qvalue"):
                groups.append(("loss", key, self._last_metrics.get(key)))
        for net_name, net, optim in (
            ("actor", self.actor, self.actor_optim),
            ("critic", self.critic, self.critic_optim),
        ):
            names = {id(p): n for n, p in net.named_parameters()}
            for name, p in net.named_parameters():
                groups.append((f"{net_name} parameter", name, p.detach()))
                if p.grad is not None:
                    groups.append((f"{net_name} gradient", name, p.grad))
            for p, state in optim.state.items():
                for sname, t in state.items():
                    if torch.is_tensor(t) and t.is_floating_point() and sname != "step":
                        groups.append(
                            (f"{net_name} optimiser state {sname}", names.get(id(p), "?"), t)
                        )
        if not groups:
            return None
        finite = torch.stack([torch.isfinite(t).all() for _, _, t in groups])
        if bool(finite.all()):
            return None
        kind, name, t = groups[int((~finite).nonzero()[0, 0])]
        bad = int((~torch.isfinite(t)).sum())
        return (
            f"non-finite {kind} {name} ({bad} of {t.numel()} element(s)) after "
            f"{self.updates} updates"
        )

    def health(self) -> dict[str, float]:
        """Per-network optimiser health for checkpoints: non-finite second-moment elements (and
        how many of them belong to the reciprocal encodings), the largest second moment, and
        every encoder's learned encoding parameters."""
        out: dict[str, float] = {"updates": float(self.updates)}
        encoding_params = {
            id(p)
            for _, encoder in self._encoders()
            for p in cast(torch.nn.Module, encoder.encoding).parameters()
        }
        for net_name, optim in (("actor", self.actor_optim), ("critic", self.critic_optim)):
            nonfinite, in_encoding, largest = 0, 0, 0.0
            for param, state in optim.state.items():
                t = state.get("exp_avg_sq")
                if torch.is_tensor(t):
                    bad = int((~torch.isfinite(t)).sum())
                    nonfinite += bad
                    in_encoding += bad if id(param) in encoding_params else 0
                    largest = max(largest, float(t.max()))
            out[f"{net_name}_optim_nonfinite"] = float(nonfinite)
            # Of those, the elements of eq. 5/9's encoding parameters (alpha; beta, p): the
            # report's diagnostic tells an overflowed alpha from a critic that blew up.
            out[f"{net_name}_optim_nonfinite_encoding"] = float(in_encoding)
            out[f"{net_name}_exp_avg_sq_max"] = largest
        for prefix, encoder in self._encoders():
            for name, value in _encoding_metrics(prefix, encoder).items():
                out[name] = float(value.detach())
        return out

    def update(self, batch: TensorDictBase) -> None:
        """One SAC update on `batch` (B transitions, TorchRL keys) with no host synchronisation.

        A batch on another device goes over in one non-blocking transfer into a `StaticBatch`
        (the host packs the next batch while the device still runs this update); in graph mode
        that buffer is the graph's input, and every batch must keep the first one's layout.
        """
        self._check_batch(batch)
        self.loss.motion_lambda.fill_(self.motion_lambda)
        if self._graphed is not None:
            metrics = self._graphed(batch)
        else:
            if batch.device != self.device:
                if self._static is None:
                    self._static = StaticBatch(batch, self.device)
                try:
                    batch = self._static.copy_(batch)
                except (KeyError, ValueError):  # another layout: eager mode may change buffers
                    self._static = StaticBatch(batch, self.device)
                    batch = self._static.copy_(batch)
            metrics = self._update_fn(batch)
        self.updates += 1
        self._last_metrics = metrics
        self._accumulate_window(metrics)

    def last_metrics(self) -> dict[str, float]:
        """Metrics of the latest update as floats (one host sync), plus lambda and counters.

        Largest phi, gradient norms (largest) and clipped fractions (mean) cover every update
        since the previous call; reading starts a new window.
        """
        if self._last_metrics is None:
            return {}
        m = self._last_metrics
        keys = list(m.keys())
        n = max(self._window_n, 1)
        tensors = [
            self._window_max[k]
            if k in self._window_max
            else self._window_sum[k] / n
            if k in self._window_sum
            else m.get(k)
            for k in keys
        ]
        values = torch.stack([t.float().reshape(()) for t in tensors]).tolist()
        self._window_max, self._window_sum, self._window_n = {}, {}, 0
        result = dict(zip(keys, values))
        result["motion_lambda"] = motion_lambda_at(
            self.updates - 1, self.model_cfg.motion_warmup_updates
        )
        result["updates"] = float(self.updates)
        return result

    def step(self, batch: TensorDictBase) -> dict[str, float]:
        """One SAC update; its losses, Q means, entropy, lambda and encoding parameters."""
        self.update(batch)
        return self.last_metrics()

    def policy_weights(self) -> PolicyWeights:
        """The actor's current weights; the version increases when updates happened since the last call."""
        if self.updates != self._published_updates:
            self.version += 1
            self._published_updates = self.updates
        arrays = {
            name: t.detach().to("cpu", torch.float32).numpy().copy()
            for name, t in self.actor.state_dict().items()
        }
        return PolicyWeights(self.version, self.motion_lambda, arrays)

    def state_dict(self) -> dict:
        """Everything needed to resume: networks, target critic, optimisers, counters, version."""
        return {
            "format": STATE_FORMAT,
            "variant": self.variant,
            "loss": self.loss.state_dict(),
            "actor_optim": self.actor_optim.state_dict(),
            "critic_optim": self.critic_optim.state_dict(),
            "updates": self.updates,
            "version": self.version,
            "published_updates": self._published_updates,
            "motion_lambda": self.motion_lambda,
        }

    def load_state_dict(self, state: dict) -> None:
        if self.captured:
            # The graph holds the optimiser state tensors it was captured with; loading new ones
            # would leave it updating the old.
            raise RuntimeError("load the learner state before the first update in graph mode")
        if state.get("format") != STATE_FORMAT:
            raise ValueError(
                f"not a learner state of format {STATE_FORMAT!r}: {state.get('format')!r}"
            )
        if state.get("variant") != self.variant:
            raise ValueError(
                f"learner state is for variant {state.get('variant')!r}, "
                f"this learner is {self.variant!r}"
            )
        # In-place copies keep the target critic bound to the target parameters.
        self.loss.load_state_dict(state["loss"])
        self.actor_optim.load_state_dict(state["actor_optim"])
        self.critic_optim.load_state_dict(state["critic_optim"])
        self.updates = int(state["updates"])
        self.version = int(state["version"])
        self._published_updates = int(state["published_updates"])
        self._last_metrics = None
