"""What one received chunk costs the learner: decode + validation, then TensorDict, per 50-row
chunk of b0's shapes, unsealed, with the run secret (HMAC) and with an Ed25519 key.

    MPLBACKEND=Agg python launch/microbench/ingest_decode.py

The figure behind docs/performance.md (Scaling): decoding between updates costs ~5 us per transition, far
less than the update time the ingest thread cost under the GIL.
"""

import time

import torch

from dclpp_dist.benchmarks.synthetic_actor import make_transition_pool
from dclpp_dist.runtime.learner_node import chunk_to_tensordict
from dclpp_dist.transport.auth import Credentials, generate_private_key, public_of
from dclpp_dist.transport.messages import (
    TransitionChunk,
    TransitionSpec,
    decode_transitions,
    encode_transitions,
)

CHUNKS, ROWS = 200, 50
SPEC = TransitionSpec(n_bins=90, channels=2, state_dim=8)


def main() -> None:
    torch.set_num_threads(1)
    pool = make_transition_pool(SPEC)
    arrays = {k: v[:ROWS] for k, v in pool.items()}
    actor_key = generate_private_key()
    key = "dclpp/bench/transitions/3"
    modes = {
        "unsealed": (None, None),
        "HMAC": (Credentials(secret=b"k" * 32),) * 2,
        "Ed25519": (
            Credentials(private_key=actor_key, learner_public_key=public_of(actor_key)),
            Credentials(
                private_key=generate_private_key(), actor_public_keys=(public_of(actor_key),)
            ),
        ),
    }
    for name, (sender, receiver) in modes.items():
        seal = None if sender is None else sender.seal("bench", key)
        check = None if receiver is None else receiver.actor_check("bench", key)
        frames = [
            encode_transitions(TransitionChunk.from_arrays(3, 1, i, i * ROWS, arrays), seal=seal)
            for i in range(CHUNKS)
        ]
        t0 = time.perf_counter()
        chunks = [decode_transitions(f, SPEC, key_actor_id=3, check=check) for f in frames]
        t1 = time.perf_counter()
        for c in chunks:
            chunk_to_tensordict(c)
        t2 = time.perf_counter()
        per_chunk_us = (t2 - t0) / CHUNKS * 1e6
        print(
            f"{name:>8}: frame {len(frames[0])} B, decode+validate "
            f"{(t1 - t0) / CHUNKS * 1e6:.0f} us, TensorDict {(t2 - t1) / CHUNKS * 1e6:.0f} us "
            f"per {ROWS}-row chunk: {per_chunk_us / ROWS:.1f} us per transition"
        )


if __name__ == "__main__":
    main()
