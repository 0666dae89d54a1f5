"""Who may say what: the signers and verifiers of `codec` seals, and one process's credentials.

Two modes, never mixed in one run:

    run secret   every process holds one HMAC-SHA256 key (sender "run"). It keeps outsiders
                 out, but any holder can seal anything: an actor host can act as the learner.
    key files    the learner signs weights, control and its status with its Ed25519 key; each
                 actor host signs its transitions and statuses with an Ed25519 key of its own
                 (`key_files`, `dclpp-dist keys init`). Actors believe the learner's public key
                 only, so an actor host cannot sign as the learner; the learner believes the
                 actor hosts' public keys and keeps every stream apart by the key that signed
                 it, so an actor host cannot speak for another one either.

Per-actor-host keys, not the run secret, for actor -> learner traffic: with one shared key any
actor host could publish on another host's actors' keys, silence a stream with a far-ahead
sequence number or inflate its loss count; keyed by signer, one host's frames never touch
another's streams, and a host whose key leaks is dropped by deleting one public key file.

The sender in a seal is the key's fingerprint (16 hex digits of SHA-256 of the raw public key),
so no name needs to agree between files. `Credentials` hold raw bytes only (they cross `spawn`
as pickles); the key objects are built lazily in the process that uses them.

Example:
    >>> creds = Credentials(private_key=actor_raw, learner_public_key=learner_pub)
    >>> frame = encode_transitions(chunk, seal=creds.seal(run_id, key))
    >>> weights = decode_weights(payload, check=creds.learner_check(run_id, key))
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from dclpp_dist.transport.codec import SCHEME_ED25519, SCHEME_HMAC_SHA256, Check, Seal

RUN_SENDER = "run"
"""The sender of every frame sealed with the run secret."""
KEY_BYTES = 32
"""Raw Ed25519 private and public keys [bytes]."""


def fingerprint(public_key: bytes) -> str:
    """The sender name of a raw Ed25519 public key: 16 hex digits of its SHA-256."""
    return hashlib.sha256(bytes(public_key)).hexdigest()[:16]


def public_of(private_key: bytes) -> bytes:
    """The raw public key of a raw Ed25519 private key."""
    key = Ed25519PrivateKey.from_private_bytes(bytes(private_key))
    return key.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def generate_private_key() -> bytes:
    """A fresh raw Ed25519 private key."""
    return Ed25519PrivateKey.generate().private_bytes(
        serialization.Encoding.Raw,
        serialization.PrivateFormat.Raw,
        serialization.NoEncryption(),
    )


class HmacKey:
    """The run secret: signs as "run" and accepts only "run"."""

    scheme = SCHEME_HMAC_SHA256
    sender = RUN_SENDER

    def __init__(self, secret: bytes | str):
        self._key = secret.encode() if isinstance(secret, str) else bytes(secret)
        if not self._key:
            raise ValueError("an HMAC secret must not be empty")

    def sign(self, message: bytes) -> bytes:
        return hmac.new(self._key, message, hashlib.sha256).digest()

    def verify(self, scheme: int, sender: str, message: bytes, tag: bytes) -> str:
        if scheme != self.scheme or sender != self.sender:
            return "unknown_sender"
        return "" if hmac.compare_digest(self.sign(message), tag) else "bad_tag"


class Ed25519Signer:
    """Signs with one Ed25519 private key; the sender is its fingerprint."""

    scheme = SCHEME_ED25519

    def __init__(self, private_key: bytes):
        self._key = Ed25519PrivateKey.from_private_bytes(bytes(private_key))
        self.sender = fingerprint(public_of(private_key))

    def sign(self, message: bytes) -> bytes:
        return self._key.sign(message)


class Ed25519Verifier:
    """Accepts seals of the given public keys only."""

    def __init__(self, public_keys: Iterable[bytes]):
        self._keys: dict[str, Ed25519PublicKey] = {
            fingerprint(k): Ed25519PublicKey.from_public_bytes(bytes(k)) for k in public_keys
        }

    @property
    def senders(self) -> frozenset[str]:
        return frozenset(self._keys)

    def verify(self, scheme: int, sender: str, message: bytes, tag: bytes) -> str:
        key = self._keys.get(sender)
        if scheme != SCHEME_ED25519 or key is None:
            return "unknown_sender"
        try:
            key.verify(tag, message)
        except InvalidSignature:
            return "bad_tag"
        return ""


@dataclass(frozen=True)
class Credentials:
    """What one process seals with and whom it believes; raw bytes only (picklable).

    Run-secret mode: `secret`. Key mode: `private_key` (the learner's, or this actor host's),
    `learner_public_key` (whom actors believe for weights and control) and, on the learner,
    `actor_public_keys` (the actor hosts it accepts). An observer may hold public keys only.
    """

    secret: bytes = b""
    private_key: bytes = b""
    learner_public_key: bytes = b""
    actor_public_keys: tuple[bytes, ...] = ()
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        keys = self.private_key or self.learner_public_key or self.actor_public_keys
        if self.secret and keys:
            raise ValueError("credentials hold a run secret or keys, not both")
        if not (self.secret or keys):
            raise ValueError("credentials hold nothing (use None for an unauthenticated run)")
        for raw in (self.private_key, self.learner_public_key, *self.actor_public_keys):
            if raw and len(raw) != KEY_BYTES:
                raise ValueError(f"an Ed25519 key is {KEY_BYTES} raw bytes, got {len(raw)}")

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_cache"] = {}  # key objects do not pickle; rebuilt on first use
        return state

    def __setstate__(self, state: Mapping) -> None:
        self.__dict__.update(state)

    @property
    def mode(self) -> str:
        """ "secret" or "keys"."""
        return "secret" if self.secret else "keys"

    @property
    def sender(self) -> str:
        """Who this process's seals name ("" if it holds no private key nor secret)."""
        if self.secret:
            return RUN_SENDER
        return fingerprint(public_of(self.private_key)) if self.private_key else ""

    def _cached(self, name: str, make: Callable[[], Any]) -> Any:
        value = self._cache.get(name)
        if value is None:
            value = self._cache[name] = make()
        return value

    def signer(self) -> HmacKey | Ed25519Signer:
        """The signer of this process's own frames (ValueError if it has nothing to sign with)."""
        if self.secret:
            return self._cached("hmac", lambda: HmacKey(self.secret))
        if not self.private_key:
            raise ValueError("these credentials hold no private key")
        return self._cached("signer", lambda: Ed25519Signer(self.private_key))

    def learner_verifier(self) -> HmacKey | Ed25519Verifier:
        """Accepts the learner only (weights, control, the learner's status)."""
        if self.secret:
            return self._cached("hmac", lambda: HmacKey(self.secret))
        if not self.learner_public_key:
            raise ValueError("these credentials hold no learner public key")
        return self._cached("learner", lambda: Ed25519Verifier([self.learner_public_key]))

    def actor_verifier(self) -> HmacKey | Ed25519Verifier:
        """Accepts the actor hosts (transitions, actor statuses)."""
        if self.secret:
            return self._cached("hmac", lambda: HmacKey(self.secret))
        return self._cached("actors", lambda: Ed25519Verifier(self.actor_public_keys))

    def seal(self, run_id: str, key: str) -> Seal:
        return Seal(self.signer(), run_id, key)

    def learner_check(self, run_id: str, key: str) -> Check:
        return Check(self.learner_verifier(), run_id, key)

    def actor_check(self, run_id: str, key: str) -> Check:
        return Check(self.actor_verifier(), run_id, key)


def credentials_of(secret: bytes | None) -> Credentials | None:
    """Run-secret credentials, or None without a secret (an unauthenticated run)."""
    return Credentials(secret=bytes(secret)) if secret else None
