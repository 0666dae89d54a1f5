"""Actor-side inference: the Gaussian-mixture actor on CPU, one observation at a time.

Weights arrive only as `PolicyWeights` messages (numpy arrays, a version, lambda):

    policy = Policy(cfg.model, "b0")
    policy.load_weights(weights)
    action = policy.act(points, state, deterministic=False, generator=rng)   # (2,) float32
"""

from __future__ import annotations

import math

import numpy as np
import torch

from dclpp_dist.config import STATE_DIM, VARIANT_CHANNELS, ModelConfig
from dclpp_dist.learning.learner import PolicyWeights
from dclpp_dist.learning.models import ACTION_DIM, Actor, mixture_mode, mixture_sample


class Policy:
    """The actor network without autograd, on CPU with one torch thread while acting."""

    def __init__(self, model_cfg: ModelConfig, variant: str) -> None:
        if variant not in VARIANT_CHANNELS:
            raise ValueError(f"unknown variant {variant!r}")
        self.variant = variant
        self.channels = VARIANT_CHANNELS[variant]
        self.actor = Actor(model_cfg, variant).eval().requires_grad_(False)
        self._tensors = self.actor.state_dict(keep_vars=True)
        self._lambda = torch.zeros(())
        self.version: int | None = None
        """Version of the loaded weights; None until `load_weights`."""

    @property
    def motion_lambda(self) -> float:
        return float(self._lambda)

    def weight_shapes(self) -> dict[str, tuple[int, ...]]:
        """Name -> shape of every array `load_weights` expects (to validate received weights)."""
        return {name: tuple(t.shape) for name, t in self._tensors.items()}

    def load_weights(self, w: PolicyWeights) -> None:
        """Copy `w` into the actor; ValueError on missing or extra names, shapes or bad values."""
        if (
            not isinstance(w.version, (int, np.integer))
            or isinstance(w.version, bool)
            or w.version < 0
        ):
            raise ValueError(f"weights version must be an integer >= 0, got {w.version!r}")
        lam = float(w.motion_lambda)
        if not (math.isfinite(lam) and 0.0 <= lam <= 1.0):
            raise ValueError(f"motion_lambda must be in [0, 1], got {w.motion_lambda!r}")
        missing = sorted(set(self._tensors) - set(w.arrays))
        extra = sorted(set(w.arrays) - set(self._tensors))
        if missing or extra:
            raise ValueError(
                f"weights do not match the {self.variant} actor: "
                f"missing {missing}, unexpected {extra}"
            )
        converted = {}
        for name, target in self._tensors.items():
            array = np.asarray(w.arrays[name])
            if array.shape != tuple(target.shape):
                raise ValueError(
                    f"weights {name!r}: shape {array.shape}, expected {tuple(target.shape)}"
                )
            if not np.issubdtype(array.dtype, np.floating):
                raise ValueError(f"weights {name!r}: dtype {array.dtype} is not floating point")
            converted[name] = torch.from_numpy(np.array(array, dtype=np.float32, order="C"))
        with torch.no_grad():
            for name, value in converted.items():
                self._tensors[name].copy_(value)
        self._lambda.fill_(lam)
        self.version = int(w.version)

    def act(
        self,
        points: np.ndarray,
        state: np.ndarray,
        deterministic: bool,
        generator: torch.Generator | np.random.Generator | None = None,
    ) -> np.ndarray:
        """Normalised action (2,) float32 in [-1, 1] for one observation (points (N, C), state (8,)).

        Stochastic actions sample the mixture with `generator` (torch or numpy; None: torch's
        global generator); deterministic ones are the squashed mean of the top-logit component.
        """
        if self.version is None:
            raise RuntimeError("Policy.act before load_weights")
        points = np.asarray(points, dtype=np.float32)
        state = np.asarray(state, dtype=np.float32)
        if points.ndim != 2 or points.shape[1] != self.channels:
            raise ValueError(
                f"{self.variant}: points must be (N, {self.channels}), got {points.shape}"
            )
        if state.shape != (STATE_DIM,):
            raise ValueError(f"state must be ({STATE_DIM},), got {state.shape}")
        threads = torch.get_num_threads()
        if threads != 1:
            torch.set_num_threads(1)
        try:
            with torch.inference_mode():
                logits, loc, scale = self.actor(
                    torch.from_numpy(points).unsqueeze(0),
                    torch.from_numpy(state).unsqueeze(0),
                    self._lambda,
                )
                if deterministic:
                    action = mixture_mode(logits, loc)
                else:
                    uniform, normal = _noise(logits.shape[-1], generator)
                    action = torch.tanh(mixture_sample(logits, loc, scale, uniform, normal))
        finally:
            if threads != 1:
                torch.set_num_threads(threads)
        return action[0].numpy().astype(np.float32, copy=False)


def _noise(n_components: int, generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Uniform (1, K) in (0, 1) for the component draw and normal (1, 2) for the Gaussian."""
    tiny = np.finfo(np.float32).tiny
    if isinstance(generator, np.random.Generator):
        uniform = torch.from_numpy(generator.random((1, n_components), dtype=np.float32))
        normal = torch.from_numpy(generator.standard_normal((1, ACTION_DIM), dtype=np.float32))
    else:
        uniform = torch.rand(1, n_components, generator=generator)
        normal = torch.randn(1, ACTION_DIM, generator=generator)
    return uniform.clamp(tiny, 1.0 - 1e-7), normal
