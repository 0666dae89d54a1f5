"""`dclpp-dist bench obs`: microseconds per scan of `observation.observe` for every variant.

The scans are synthetic but shaped like the paper's FMCW LiDAR (540 beams over 2π·539/540,
0.02-15 m, some invalid beams and a few wholly empty bins, radial and planar velocities),
drawn from a fixed seed so that runs are comparable.
"""

from __future__ import annotations

import argparse
import time

from dclpp_dist.cli_util import positive_int, print_json

TARGET_US = 300
"""Budget of one full observation, ≈3 % of a ~10 ms IR-SIM step [µs]."""
N_BEAMS = 540
N_DISTINCT_SCANS = 32
WARMUP_CALLS = 50


def register(subparsers) -> None:
    parser = subparsers.add_parser("obs", help="observation cost per scan for each variant")
    parser.add_argument(
        "--scans", type=positive_int, default=2000, help="timed scans per variant (default 2000)"
    )
    parser.add_argument(
        "--rule",
        choices=("range", "clearance"),
        default="range",
        help="pooling rule (default: range, the paper's)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the synthetic scans")
    parser.set_defaults(handler=run)


def make_scans(seed: int, n_scans: int = N_DISTINCT_SCANS, n_beams: int = N_BEAMS):
    """Synthetic (ranges, angles, valid, radial_velocity, relative_velocity_body) tuples."""
    import numpy as np

    rng = np.random.default_rng(seed)
    half_span = np.pi * (n_beams - 1) / n_beams
    angles = np.linspace(-half_span, half_span, n_beams)
    scans = []
    for _ in range(n_scans):
        ranges = rng.uniform(0.3, 15.0, n_beams)
        valid = rng.random(n_beams) > 0.1
        start = int(rng.integers(0, n_beams - 30))
        valid[start : start + 30] = False  # a run of misses: several empty bins
        ranges[~valid] = 15.0
        relative_velocity = rng.normal(0.0, 1.0, (n_beams, 2))
        relative_velocity[~valid] = 0.0
        radial_velocity = relative_velocity[:, 0] * np.cos(angles) + relative_velocity[
            :, 1
        ] * np.sin(angles)
        scans.append((ranges, angles, valid, radial_velocity, relative_velocity))
    return scans


def time_variant(variant: str, scans, n_timed: int, rule: str) -> float:
    """Mean wall time of one `observe` call [µs], after warm-up."""
    from dclpp_dist.sim.observation import observe

    n = len(scans)
    for i in range(WARMUP_CALLS):
        observe(variant, *scans[i % n], rule=rule)
    start = time.perf_counter()
    for i in range(n_timed):
        observe(variant, *scans[i % n], rule=rule)
    return (time.perf_counter() - start) / n_timed * 1e6


def run(args: argparse.Namespace) -> int:
    from dclpp_dist.config import VARIANTS

    scans = make_scans(args.seed)
    us_per_scan = {}
    for variant in VARIANTS:
        us_per_scan[variant] = round(time_variant(variant, scans, args.scans, args.rule), 2)
        print(f"{variant:8s} {us_per_scan[variant]:8.2f} us/scan")
    print_json(
        {
            "us_per_scan": us_per_scan,
            "scans": args.scans,
            "beams": N_BEAMS,
            "n_bins": 90,
            "rule": args.rule,
            "target_us": TARGET_US,
        }
    )
    return 0
