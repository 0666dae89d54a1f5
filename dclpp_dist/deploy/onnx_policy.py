"""An exported policy as the robot runs it: onnxruntime on one CPU thread, plus its sidecar.

policy = OnnxPolicy.load("policy.onnx")            # reads policy.onnx.json beside it
policy.sidecar["variant"], policy.angles_rad       # (N,) beam angles, sensor frame
action = policy.act(points (n_bins, C), state (8,))   # (2,) float32 in [-1, 1]
actions = policy.act_batch(points (B, n_bins, C), state (B, 8))
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from dclpp_dist.deploy.export import POINT_CHANNELS, SIDECAR_FORMAT, STATE_LAYOUT, sidecar_path
from dclpp_dist.errors import UserError

_REQUIRED = (
    "format",
    "variant",
    "n_bins",
    "pooling_rule",
    "footprint",
    "sensor",
    "v_max_mps",
    "omega_max_radps",
    "state_layout",
    "checkpoint_step",
    "package_version",
)


def read_sidecar(onnx_path: str | Path) -> dict[str, Any]:
    """The sidecar of `onnx_path`, checked; UserError when missing, unreadable or foreign."""
    path = sidecar_path(onnx_path)
    try:
        doc = json.loads(path.read_text())
    except OSError:
        raise UserError(f"sidecar not found: {path} (written by `dclpp-dist export`)") from None
    except ValueError as exc:
        raise UserError(f"{path}: not JSON ({exc})") from None
    if not isinstance(doc, dict) or any(k not in doc for k in _REQUIRED):
        raise UserError(f"{path}: not a dclpp-dist policy sidecar (missing keys)")
    if doc["format"] != SIDECAR_FORMAT:
        raise UserError(
            f"{path}: sidecar format {doc['format']!r} is not supported "
            f"(this version reads {SIDECAR_FORMAT})"
        )
    if doc["variant"] not in POINT_CHANNELS or list(doc["state_layout"]) != list(STATE_LAYOUT):
        raise UserError(f"{path}: unknown variant or state layout")
    return doc


def beam_angles(sidecar: dict[str, Any]) -> np.ndarray:
    """(N,) beam angles in the sensor frame [rad], spaced as IR-SIM spaces them."""
    s = sidecar["sensor"]
    return np.linspace(float(s["angle_min_rad"]), float(s["angle_max_rad"]), num=int(s["beams"]))


class OnnxPolicy:
    """onnxruntime session of an exported policy (single-threaded: a robot computer is shared)."""

    def __init__(self, session, sidecar: dict[str, Any]) -> None:
        self.session = session
        self.sidecar = sidecar
        self.variant = sidecar["variant"]
        self.channels = len(POINT_CHANNELS[self.variant])
        self.n_bins = int(sidecar["n_bins"])
        self.angles_rad = beam_angles(sidecar)

    @classmethod
    def load(cls, onnx_path: str | Path, threads: int = 1) -> OnnxPolicy:
        import onnxruntime as ort

        p = Path(onnx_path)
        if not p.is_file():
            raise UserError(f"policy not found: {p}")
        sidecar = read_sidecar(p)
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.log_severity_level = 3
        try:
            session = ort.InferenceSession(str(p), options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            text = str(exc).strip()
            first = text.splitlines()[0][:160] if text else type(exc).__name__
            raise UserError(f"{p}: not a loadable ONNX model ({first})") from None
        return cls(session, sidecar)

    def act_batch(self, points: np.ndarray, state: np.ndarray) -> np.ndarray:
        """(B, 2) float32 actions for (B, n_bins, C) points and (B, 8) states."""
        return self.session.run(
            None,
            {
                "points": np.ascontiguousarray(points, np.float32),
                "state": np.ascontiguousarray(state, np.float32),
            },
        )[0]

    def act(self, points: np.ndarray, state: np.ndarray) -> np.ndarray:
        """(2,) float32 action for one observation."""
        return self.act_batch(
            np.asarray(points, np.float32)[None], np.asarray(state, np.float32)[None]
        )[0]


__all__ = ["OnnxPolicy", "beam_angles", "read_sidecar"]
