"""ONNX export of a checkpoint's deterministic policy, with the sidecar JSON that builds its input.

The graph maps `points` (B, n_bins, C) float32 and `state` (B, 8) float32 to `action` (B, 2)
float32 in [-1, 1]: tanh of the highest-logit mixture component's mean (`models.mixture_mode`),
with the learned encodings (α, or β and p) and the checkpoint's motion factor λ inside the graph.
The batch dimension is dynamic. The sidecar `<out>.json` (SIDECAR_FORMAT) holds everything a
drive node needs to build that input from a raw scan with `observation.observe`:

    sidecar = export_checkpoint("runs/b0/checkpoints/step_000200000.pt", "policy.onnx")
    sidecar["variant"], sidecar["sensor"]["beams"], sidecar["state_layout"]
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import math
import warnings
from pathlib import Path
from typing import Any

from dclpp_dist import __version__
from dclpp_dist.errors import UserError

SIDECAR_FORMAT = 1
"""Version of the sidecar JSON layout; readers reject other versions."""
INPUT_NAMES = ("points", "state")
OUTPUT_NAMES = ("action",)
OPSET = 18
"""ONNX opset of the exported graph."""
STATE_LAYOUT = (
    "goal_distance_m",
    "goal_bearing_rad",
    "v_mps",
    "omega_radps",
    "v_max_mps",
    "omega_max_radps",
    "accel_v_max_mps2",
    "accel_omega_max_radps2",
)
"""Eq. (2): the 8 entries of `state`, in order; the goal bearing is body frame, in [-π, π)."""
POINT_CHANNELS = {
    "e3": ("cos_bearing", "sin_bearing", "range_m"),
    "b0": ("cos_bearing", "sin_bearing", "clearance_m"),
    "b0_prec": ("cos_bearing", "sin_bearing", "clearance_m"),
    "f1": ("cos_bearing", "sin_bearing", "clearance_m", "gate"),
    "g2": (
        "cos_bearing",
        "sin_bearing",
        "clearance_m",
        "entry",
        "one_minus_dmin_bar",
        "entry_times_one_minus_te_bar",
    ),
}
"""Columns of `points` per variant (`observation.py` builds them)."""


def sidecar_path(onnx_path: str | Path) -> Path:
    """`policy.onnx` -> `policy.onnx.json`."""
    p = Path(onnx_path)
    return p.with_name(p.name + ".json")


def make_sidecar(cfg, meta: dict[str, Any]) -> dict[str, Any]:
    """The sidecar document of a checkpoint's config and evaluation meta."""
    s, o = cfg.scenario, cfg.observation
    # IR-SIM spaces the beams over 2π (N-1)/N from -range/2 to +range/2 (see env.world_config).
    angle_range = 2 * math.pi * (s.lidar_beams - 1) / s.lidar_beams
    return {
        "format": SIDECAR_FORMAT,
        "package_version": __version__,
        "checkpoint_step": int(meta["env_steps"]),
        "policy_version": int(meta["policy_version"]),
        "motion_lambda": float(meta["motion_lambda"]),
        "variant": o.variant,
        "inputs": {
            "points": ["batch", o.n_bins, len(POINT_CHANNELS[o.variant])],
            "state": ["batch", len(STATE_LAYOUT)],
        },
        "outputs": {"action": ["batch", 2]},
        "point_channels": list(POINT_CHANNELS[o.variant]),
        "state_layout": list(STATE_LAYOUT),
        "footprint": {
            "shape": "rectangle",
            "half_length_m": s.robot_half_length_m,
            "half_width_m": s.robot_half_width_m,
        },
        "sensor": {
            "pose_body": [0.0, 0.0, 0.0],
            "beams": s.lidar_beams,
            "angle_min_rad": -angle_range / 2,
            "angle_max_rad": angle_range / 2,
            "range_min_m": s.lidar_range_min_m,
            "range_max_m": s.lidar_range_max_m,
        },
        "n_bins": o.n_bins,
        "pooling_rule": o.pooling_rule,
        "v_max_mps": s.v_max_mps,
        "omega_max_radps": s.omega_max_radps,
        "step_time_s": s.step_time_s,
        "accel_v_range_mps2": [s.accel_v_min_mps2, s.accel_v_max_mps2],
        "accel_omega_range_radps2": [s.accel_omega_min_radps2, s.accel_omega_max_radps2],
        "action": "v = (a_v + 1) v_max / 2, omega = a_omega omega_max, a clipped to [-1, 1]",
    }


def deterministic_module(cfg, weights):
    """An nn.Module (points, state) -> action (B, 2) holding the checkpoint's actor and λ."""
    import torch

    from dclpp_dist.evaluation.evaluate import make_policy
    from dclpp_dist.learning.models import mixture_mode

    class DeterministicActor(torch.nn.Module):
        def __init__(self, actor, motion_lambda: float) -> None:
            super().__init__()
            self.actor = actor
            self.register_buffer("motion_lambda", torch.tensor(float(motion_lambda)))

        def forward(self, points, state):
            logits, loc, _ = self.actor(points, state, self.motion_lambda)
            return mixture_mode(logits, loc)

    policy = make_policy(cfg, weights)
    return DeterministicActor(policy.actor, weights.motion_lambda).eval()


def export_checkpoint(checkpoint: str | Path, out: str | Path) -> dict[str, Any]:
    """Write `out` (ONNX) and its sidecar for `checkpoint`; UserError for a bad checkpoint."""
    import torch

    from dclpp_dist.config import VARIANT_CHANNELS
    from dclpp_dist.evaluation.evaluate import load_for_evaluation

    loaded = load_for_evaluation(checkpoint)
    out = Path(out)
    if not out.parent.is_dir():
        raise UserError(f"--out: directory {out.parent} does not exist")
    cfg = loaded.config
    module = deterministic_module(cfg, loaded.weights)
    channels = VARIANT_CHANNELS[cfg.observation.variant]
    example = (torch.zeros(2, cfg.observation.n_bins, channels), torch.zeros(2, 8))
    batch = torch.export.Dim("batch", min=1)
    # torch's dynamo exporter: the TorchScript one (dynamo=False) fails on this network (its
    # constant folding breaks on F1; without folding, the G2 graph does not load). It narrates
    # its passes on stdout and warns about optional packages: keep a command's stdout clean.
    onnx_log = logging.getLogger("torch.onnx")
    level = onnx_log.level
    onnx_log.setLevel(logging.ERROR)
    try:
        with torch.no_grad(), contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            program = torch.onnx.export(
                module,
                example,
                input_names=list(INPUT_NAMES),
                output_names=list(OUTPUT_NAMES),
                dynamo=True,
                dynamic_shapes=({0: batch}, {0: batch}),
                opset_version=OPSET,
                verbose=False,
            )
    finally:
        onnx_log.setLevel(level)
    program.save(str(out))
    sidecar = make_sidecar(cfg, loaded.meta)
    sidecar_path(out).write_text(json.dumps(sidecar, indent=1) + "\n")
    return sidecar


__all__ = [
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "POINT_CHANNELS",
    "SIDECAR_FORMAT",
    "STATE_LAYOUT",
    "deterministic_module",
    "export_checkpoint",
    "make_sidecar",
    "sidecar_path",
]
