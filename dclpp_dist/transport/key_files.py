"""Key files on disk: `dclpp-dist keys init` writes one folder per host, each role loads its own.

    DIR/                          0700
      learner/                    the learner's host: --keys DIR/learner
        learner.key               its private key: signs weights, control, its status
        learner.pub
        actor.key                 the key of this host's own actors (`train`, a local `actor`)
        actors/<host>.pub         every actor host the learner accepts (`local` is actor.key's)
      <host>/                     one actor host: --keys DIR/<host>
        actor.key                 its private key: signs its transitions and statuses
        learner.pub               whom its actors believe for weights and control

Every file is written 0600 and every folder 0700. Keys are PEM (PKCS#8 private, SubjectPublicKeyInfo
public), so `openssl pkey` reads them. An actor host is dropped by deleting its `.pub` on the
learner's host (the learner reads the folder at start). A problem with a file is one UserError
line, never a traceback.
"""

from __future__ import annotations

import logging
import os
import stat
from pathlib import Path

from cryptography.exceptions import UnsupportedAlgorithm
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from dclpp_dist.errors import UserError
from dclpp_dist.transport.auth import Credentials, generate_private_key, public_of
from dclpp_dist.transport.keys import valid_run_id

LEARNER_KEY = "learner.key"
LEARNER_PUB = "learner.pub"
ACTOR_KEY = "actor.key"
ACTORS_DIR = "actors"
LOCAL_HOST = "local"
"""The name of the learner host's own actor key among the accepted actor hosts."""
LEARNER_DIR = "learner"
MAX_KEY_FILE_BYTES = 4096
ROLES = ("learner", "actor")

_log = logging.getLogger("dclpp.keys")


def _pem_private(raw: bytes) -> bytes:
    return Ed25519PrivateKey.from_private_bytes(raw).private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _pem_public(raw: bytes) -> bytes:
    return Ed25519PublicKey.from_public_bytes(raw).public_bytes(
        serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
    )


def _write(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)  # whatever the umask


def _mkdir(path: Path) -> None:
    path.mkdir(mode=0o700)
    os.chmod(path, 0o700)


def check_host_names(names: list[str]) -> None:
    """UserError unless every actor host name is letters, digits, '-' or '_', and unique."""
    for name in names:
        if not valid_run_id(name) or len(name) > 64:
            raise UserError(f"actor host name {name!r}: use 1-64 letters, digits, '-' or '_'")
        if name in (LEARNER_DIR, LOCAL_HOST):
            raise UserError(f"actor host name {name!r} is reserved; choose another")
    if len(set(names)) != len(names):
        raise UserError("actor host names must be distinct")


def init_key_dir(directory: Path, actor_hosts: list[str]) -> list[Path]:
    """Write a new key folder (layout above) for the learner and `actor_hosts`; returns the
    per-host folders. Refuses a folder that exists and is not empty."""
    check_host_names(actor_hosts)
    directory = Path(directory)
    if directory.exists() and (not directory.is_dir() or any(directory.iterdir())):
        raise UserError(f"{directory} exists and is not an empty folder; choose a new one")
    try:
        if not directory.exists():
            directory.parent.mkdir(parents=True, exist_ok=True)
            _mkdir(directory)
        os.chmod(directory, 0o700)
        learner_raw = generate_private_key()
        learner_dir = directory / LEARNER_DIR
        _mkdir(learner_dir)
        _mkdir(learner_dir / ACTORS_DIR)
        _write(learner_dir / LEARNER_KEY, _pem_private(learner_raw))
        _write(learner_dir / LEARNER_PUB, _pem_public(public_of(learner_raw)))
        hosts = [learner_dir]
        for name in [LOCAL_HOST, *actor_hosts]:
            actor_raw = generate_private_key()
            _write(learner_dir / ACTORS_DIR / f"{name}.pub", _pem_public(public_of(actor_raw)))
            if name == LOCAL_HOST:
                _write(learner_dir / ACTOR_KEY, _pem_private(actor_raw))
                continue
            host_dir = directory / name
            _mkdir(host_dir)
            _write(host_dir / ACTOR_KEY, _pem_private(actor_raw))
            _write(host_dir / LEARNER_PUB, _pem_public(public_of(learner_raw)))
            hosts.append(host_dir)
    except OSError as exc:
        raise UserError(f"cannot write keys in {directory}: {exc.strerror or exc}") from None
    return hosts


def _read(path: Path) -> bytes:
    try:
        info = path.stat()
        if not stat.S_ISREG(info.st_mode):
            raise UserError(f"key file {path} is not a regular file")
        with path.open("rb") as f:
            data = f.read(MAX_KEY_FILE_BYTES + 1)
    except FileNotFoundError:
        raise UserError(f"key file not found: {path}") from None
    except OSError as exc:
        raise UserError(f"cannot read key file {path}: {exc.strerror or exc}") from None
    if len(data) > MAX_KEY_FILE_BYTES:
        raise UserError(f"key file {path} is longer than {MAX_KEY_FILE_BYTES} bytes")
    return data


def load_private_key(path: Path) -> bytes:
    """The raw Ed25519 private key in a PEM file (a warning if group or others may read it)."""
    data = _read(path)
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError, UnsupportedAlgorithm):
        raise UserError(f"key file {path}: not an unencrypted PEM private key") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise UserError(f"key file {path}: not an Ed25519 private key")
    mode = path.stat().st_mode
    if mode & (stat.S_IRGRP | stat.S_IROTH):
        _log.warning(
            "key file %s is readable by group or others (mode %o); chmod 600 it",
            path,
            stat.S_IMODE(mode),
        )
    return key.private_bytes(
        serialization.Encoding.Raw, serialization.PrivateFormat.Raw, serialization.NoEncryption()
    )


def load_public_key(path: Path) -> bytes:
    """The raw Ed25519 public key in a PEM file."""
    data = _read(path)
    try:
        key = serialization.load_pem_public_key(data)
    except (ValueError, TypeError, UnsupportedAlgorithm):
        raise UserError(f"key file {path}: not a PEM public key") from None
    if not isinstance(key, Ed25519PublicKey):
        raise UserError(f"key file {path}: not an Ed25519 public key")
    return key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def load_credentials(directory: str | Path, role: str) -> Credentials:
    """The credentials `role` ("learner" or "actor") takes from a host's key folder."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    d = Path(directory)
    if not d.is_dir():
        raise UserError(f"--keys {d}: no such folder (make one with `dclpp-dist keys init`)")
    if role == "actor":
        return Credentials(
            private_key=load_private_key(d / ACTOR_KEY),
            learner_public_key=load_public_key(d / LEARNER_PUB),
        )
    private = load_private_key(d / LEARNER_KEY)
    if (d / LEARNER_PUB).exists() and load_public_key(d / LEARNER_PUB) != public_of(private):
        raise UserError(f"{d / LEARNER_PUB} is not the public key of {d / LEARNER_KEY}")
    actors_dir = d / ACTORS_DIR
    pubs = sorted(actors_dir.glob("*.pub")) if actors_dir.is_dir() else []
    if not pubs:
        raise UserError(f"{actors_dir} holds no actor host's .pub file: no actor could send")
    return Credentials(
        private_key=private,
        learner_public_key=public_of(private),
        actor_public_keys=tuple(load_public_key(p) for p in pubs),
    )


def run_credentials(role: str, keys_dir: str = "", secret_file: str = "") -> Credentials | None:
    """A process's credentials: key files (`transport.keys_dir`), else the run secret
    (`transport.secret_file` or $DCLPP_SECRET), else None with one warning."""
    from dclpp_dist.transport.auth import credentials_of
    from dclpp_dist.transport.secret import ENV_VAR, load_secret, run_secret

    if keys_dir:
        if secret_file or os.environ.get(ENV_VAR) is not None:
            load_secret(secret_file or None)  # its own errors first
            raise UserError(
                f"--keys and a run secret ({ENV_VAR} or transport.secret_file) exclude each "
                "other: use one"
            )
        return load_credentials(keys_dir, role)
    return credentials_of(run_secret(secret_file))
