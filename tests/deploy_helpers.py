"""Shared pieces of the deploy tests: tiny checkpoints with non-trivial learned encodings."""

import torch

from dclpp_dist.config import load_config
from dclpp_dist.learning.checkpoint import save_checkpoint

TINY_SCENARIO = [
    "scenario.n_obstacles=3",
    "scenario.n_obstacles_consider_robot=1",
    "scenario.max_steps=60",
    "run.seed=7",
]
TINY_MODEL = [
    "model.encoder_channels=[16,16]",
    "model.hidden_width=32",
    "model.n_hidden_layers=2",
    "model.n_mixture_components=3",
]


def deploy_config(variant, extra=(), tiny_model=True):
    return load_config(
        [],
        [
            *TINY_SCENARIO,
            *(TINY_MODEL if tiny_model else ()),
            f"observation.variant={variant}",
            *extra,
        ],
    ).checked()


def write_policy_checkpoint(
    run_dir, variant, cfg=None, env_steps=1000, seed=0, scale=20.0, motion_lambda=0.6
):
    """A checkpoint of a randomly initialised learner whose actor weights are scaled up (so
    that actions spread over [-1, 1] and the robot turns), with learned encodings away from
    their initial values and, for F1/G2, a motion factor strictly inside (0, 1)."""
    from dclpp_dist.learning.learner import Learner

    cfg = cfg or deploy_config(variant)
    torch.manual_seed(seed)
    learner = Learner(cfg.model, cfg.sac, cfg.observation.variant)
    w = learner.policy_weights()
    policy = {}
    for name, array in w.arrays.items():
        t = torch.from_numpy(array.copy())
        if name.endswith("encoding.alpha"):
            t.fill_(0.15)
        elif name.endswith("encoding.beta_raw"):
            t.fill_(0.4)
        elif name.endswith("encoding.p_raw"):
            t.fill_(-0.7)
        elif name.startswith("head."):
            t.mul_(scale)
        policy[name] = t
    payload = {
        "policy": policy,
        "policy_version": 5,
        "motion_lambda": motion_lambda,
        "variant": cfg.observation.variant,
        "config": cfg.to_dict(),
        "episodes": 0,
        "counters": {"env_steps": env_steps},
        "learner": learner.state_dict(),
    }
    return save_checkpoint(run_dir, env_steps, payload)
