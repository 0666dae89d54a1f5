"""Transport between learner and actors: wire format, typed messages, keys and two buses.

    codec.py      versioned header + JSON metadata + raw arrays; optional HMAC (no zenoh)
    messages.py   transition chunks, weights, control; validation; SequenceTracker
    keys.py       every key expression of a run: dclpp/<run_id>/...
    bus.py        the Bus protocol both buses implement
    local_bus.py  in-process bus (serial mode, tests)
    zenoh_bus.py  Zenoh bus, the only importer of zenoh: import it explicitly where needed

Importing this package does not import zenoh.
"""

from dclpp_dist.transport.bus import AliveWatcher, Bus, BusClosed, BusError, Handle, Subscription
from dclpp_dist.transport.codec import CodecError, Message, decode, encode
from dclpp_dist.transport.keys import KeyFormatError, Keys
from dclpp_dist.transport.local_bus import LocalBus
from dclpp_dist.transport.messages import (
    Control,
    Kind,
    MessageError,
    SequenceTracker,
    SeqVerdict,
    TransitionChunk,
    TransitionSpec,
    Weights,
    decode_control,
    decode_transitions,
    decode_weights,
    encode_control,
    encode_transitions,
    encode_weights,
)

__all__ = [
    "AliveWatcher",
    "Bus",
    "BusClosed",
    "BusError",
    "CodecError",
    "Control",
    "Handle",
    "KeyFormatError",
    "Keys",
    "Kind",
    "LocalBus",
    "Message",
    "MessageError",
    "SeqVerdict",
    "SequenceTracker",
    "Subscription",
    "TransitionChunk",
    "TransitionSpec",
    "Weights",
    "decode",
    "decode_control",
    "decode_transitions",
    "decode_weights",
    "encode",
    "encode_control",
    "encode_transitions",
    "encode_weights",
]
