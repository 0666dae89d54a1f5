"""`dclpp-dist bench transport`: transition chunks per second through Zenoh over loopback.

A spawned child process (a Zenoh client, like an actor) encodes and puts B0-shaped chunks
(points (T, 90, 3) float32 and the rest of a transition) as fast as it can with BLOCK; the
parent (a Zenoh peer, like the learner) receives, decodes and validates each one and counts
loss by sequence number. Shared memory is off, so the figures hold for a real link's software
path rather than for same-host shared memory (which is 3-5x faster).
"""

from __future__ import annotations

import argparse
import socket
import time

from dclpp_dist.cli_util import positive_int, print_json

RUN_ID = "bench"
ACTOR_ID = 0
N_BINS, CHANNELS, STATE_DIM = 90, 3, 8
SUBSCRIBER_CAPACITY = 64
CONNECT_TIMEOUT_MS = 20_000
START_TIMEOUT_S = 30.0
DRAIN_TIMEOUT_S = 5.0


def register(subparsers) -> None:
    parser = subparsers.add_parser("transport", help="transition chunks/s through Zenoh (loopback)")
    parser.add_argument(
        "--seconds", type=float, default=3.0, help="how long the publisher sends (default 3)"
    )
    parser.add_argument(
        "--chunk", type=positive_int, default=50, help="transitions per chunk (default 50)"
    )
    parser.set_defaults(handler=run)


def make_arrays(n: int, seed: int = 0) -> dict:
    """Random transition arrays of B0's shapes with `n` rows."""
    import numpy as np

    rng = np.random.default_rng(seed)
    points = rng.uniform(-1.0, 1.0, (n, N_BINS, CHANNELS)).astype(np.float32)
    state = rng.uniform(-1.0, 1.0, (n, STATE_DIM)).astype(np.float32)
    return dict(
        policy_version=np.zeros(n, np.int64),
        points=points,
        state=state,
        action=rng.uniform(-1.0, 1.0, (n, 2)).astype(np.float32),
        next_points=np.roll(points, -1, axis=0),
        next_state=np.roll(state, -1, axis=0),
        reward=rng.normal(0.0, 1.0, n).astype(np.float32),
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
    )


def publish(endpoint: str, chunk_transitions: int, seconds: float, results) -> None:
    """Child process: put chunks for `seconds`, then report what it sent on `results`."""
    from dclpp_dist.transport.keys import Keys
    from dclpp_dist.transport.messages import TransitionChunk, encode_transitions, new_incarnation
    from dclpp_dist.transport.zenoh_bus import ZenohBus

    bus = ZenohBus.open("client", connect=[endpoint], connect_timeout_ms=CONNECT_TIMEOUT_MS)
    try:
        key = Keys(RUN_ID).transitions(ACTOR_ID)
        deadline = time.monotonic() + START_TIMEOUT_S
        while not bus.has_subscribers(key) and time.monotonic() < deadline:
            time.sleep(0.01)
        arrays, incarnation = make_arrays(chunk_transitions), new_incarnation()
        seq = 0
        start = time.monotonic()
        while time.monotonic() - start < seconds:
            chunk = TransitionChunk.from_arrays(
                ACTOR_ID, incarnation, seq, seq * chunk_transitions, arrays
            )
            bus.put(key, encode_transitions(chunk))
            seq += 1
        results.put((incarnation, seq, seq * chunk_transitions, time.monotonic() - start))
    finally:
        bus.close()


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(args: argparse.Namespace) -> int:
    import multiprocessing
    import queue

    from dclpp_dist.errors import UserError
    from dclpp_dist.transport.codec import CodecError
    from dclpp_dist.transport.keys import Keys
    from dclpp_dist.transport.messages import SequenceTracker, TransitionSpec, decode_transitions
    from dclpp_dist.transport.zenoh_bus import ZenohBus

    if not 0 < args.seconds <= 600:
        raise UserError(f"--seconds must be in (0, 600], got {args.seconds}")
    keys = Keys(RUN_ID)
    spec = TransitionSpec(N_BINS, CHANNELS, STATE_DIM, max_transitions=args.chunk)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    bus = ZenohBus.open("peer", listen=[endpoint], shared_memory=False)
    ctx = multiprocessing.get_context("spawn")  # never fork a process that opened a session
    results = ctx.Queue()
    child = ctx.Process(
        target=publish, args=(endpoint, args.chunk, args.seconds, results), daemon=True
    )
    tracker = SequenceTracker()
    chunks = transitions = nbytes = rejected = 0
    first_s = last_s = None
    sent = None
    try:
        sub = bus.subscribe(keys.transitions_all(), capacity=SUBSCRIBER_CAPACITY)
        child.start()
        give_up = time.monotonic() + START_TIMEOUT_S + args.seconds + DRAIN_TIMEOUT_S
        drain_until = None
        while time.monotonic() < give_up:
            item = sub.recv(0.05)
            if item is not None:
                key, payload = item
                try:
                    chunk = decode_transitions(
                        payload, spec, key_actor_id=keys.parse_transitions(key)
                    )
                except CodecError:
                    rejected += 1
                    continue
                verdict = tracker.observe(
                    chunk.actor_id,
                    chunk.incarnation,
                    chunk.seq,
                    chunk.first_transition_index,
                    chunk.n_transitions,
                )
                if verdict.accepted:
                    last_s = time.monotonic()
                    first_s = first_s or last_s
                    chunks += 1
                    transitions += chunk.n_transitions
                    nbytes += len(payload)
            if sent is None:
                try:
                    sent = results.get_nowait()
                    drain_until = time.monotonic() + DRAIN_TIMEOUT_S
                except queue.Empty:
                    if not child.is_alive() and results.empty():
                        break
            elif chunks >= sent[1] or time.monotonic() > drain_until:
                break
    finally:
        bus.close()
        child.join(10)
        if child.is_alive():
            child.kill()
            child.join(5)
    if sent is None:
        raise UserError("the publisher process did not finish (see its error above)")
    incarnation, sent_chunks, sent_transitions, publish_s = sent
    window_s = max((last_s or 0.0) - (first_s or 0.0), 1e-9)
    # Loss by sequence number: gaps seen inside the stream plus the tail never received.
    next_seq, next_index = tracker.expected(ACTOR_ID, incarnation) or (0, 0)
    tail_chunks, tail_transitions = sent_chunks - next_seq, sent_transitions - next_index
    result = {
        "transitions_per_s": round(transitions / window_s, 1),
        "chunks_per_s": round(chunks / window_s, 1),
        "mb_per_s": round(nbytes / window_s / 1e6, 2),
        "chunk_transitions": args.chunk,
        "chunk_bytes": nbytes // max(chunks, 1),
        "chunks_received": chunks,
        "chunks_sent": sent_chunks,
        "lost": tracker.lost_transitions + tail_transitions,
        "lost_chunks": tracker.lost_chunks + tail_chunks,
        "rejected": rejected + tracker.rejected,
        "seconds": round(window_s, 3),
        "publisher_chunks_per_s": round(sent_chunks / max(publish_s, 1e-9), 1),
        "shared_memory": False,
    }
    print(
        f"{result['chunks_per_s']:.0f} chunks/s, {result['transitions_per_s']:.0f} transitions/s,"
        f" {result['mb_per_s']:.1f} MB/s, lost {result['lost']} transitions"
    )
    print_json(result)
    return 0
