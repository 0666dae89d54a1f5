"""The run secret that authenticates every frame (HMAC-SHA256 seals, `auth.HmacKey`): where it
comes from.

A run is authenticated when every process is given the same secret, through the environment
variable `DCLPP_SECRET` or a file named by `transport.secret_file` (e.g. a Docker secret under
/run/secrets), or key files instead (`key_files`, which also stop an actor host from acting as
the learner). Without either, anyone who can reach the learner's endpoint can inject
transitions or weights; each process then logs one warning. The secret never travels on the bus.

Example:
    >>> secret = load_secret(cfg.transport.secret_file or None)   # bytes, or None
    >>> if secret is None:
    ...     warn_unauthenticated_once(log)
    >>> frame = encode_transitions(chunk, seal=Credentials(secret=secret).seal(run_id, key))
"""

from __future__ import annotations

import logging
import os
import stat
import threading
from collections.abc import Mapping
from pathlib import Path

from dclpp_dist.errors import UserError

ENV_VAR = "DCLPP_SECRET"
MAX_SECRET_BYTES = 4096
"""A longer secret file is refused: it is the wrong file (or /dev/zero)."""
MIN_SECRET_BYTES = 16
"""Shorter secrets work but draw a warning: they can be guessed offline from one frame."""

_log = logging.getLogger("dclpp.secret")
_warned_lock = threading.Lock()
_warned = False  # per process: one warning however many buses or nodes it opens


def _read_file(path: Path) -> bytes:
    try:
        info = path.stat()
    except FileNotFoundError:
        raise UserError(f"secret file not found: {path}") from None
    except OSError as exc:
        raise UserError(f"cannot read secret file {path}: {exc.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        raise UserError(f"secret file {path} is not a regular file")
    try:
        with path.open("rb") as f:
            data = f.read(MAX_SECRET_BYTES + 1)
    except OSError as exc:
        raise UserError(f"cannot read secret file {path}: {exc.strerror}") from None
    if len(data) > MAX_SECRET_BYTES:
        raise UserError(f"secret file {path} is longer than {MAX_SECRET_BYTES} bytes")
    # Docker secrets are often mounted 0444: readable by others is a warning, not a refusal.
    if info.st_mode & (stat.S_IRGRP | stat.S_IROTH):
        _log.warning(
            "secret file %s is readable by group or others (mode %o); chmod 600 it",
            path,
            stat.S_IMODE(info.st_mode),
        )
    return data


def load_secret(secret_file: str | None, environ: Mapping[str, str] | None = None) -> bytes | None:
    """The run secret from `$DCLPP_SECRET` or `secret_file`, or None when neither is set.

    Surrounding whitespace (the newline `echo` adds) is stripped. A missing, unreadable or empty
    file, an empty variable, or a variable and a file that disagree are UserErrors.
    """
    environ = os.environ if environ is None else environ
    from_env = environ.get(ENV_VAR)
    secret = None
    if from_env is not None:
        secret = from_env.strip().encode("utf-8")
        if not secret:
            raise UserError(f"{ENV_VAR} is set but empty (unset it to run unauthenticated)")
    if secret_file:
        from_file = _read_file(Path(secret_file)).strip()
        if not from_file:
            raise UserError(f"secret file {secret_file} is empty")
        if secret is not None and secret != from_file:
            raise UserError(
                f"{ENV_VAR} and secret file {secret_file} hold different secrets; set only one"
            )
        secret = from_file
    if secret is not None and len(secret) < MIN_SECRET_BYTES:
        _log.warning(
            "the run secret is only %d bytes; use at least %d random bytes "
            "(e.g. `openssl rand -hex 32`)",
            len(secret),
            MIN_SECRET_BYTES,
        )
    return secret


def warn_unauthenticated_once(logger: logging.Logger) -> bool:
    """Log, once per process, that frames are not authenticated; True if this call logged it."""
    global _warned
    with _warned_lock:
        if _warned:
            return False
        _warned = True
    logger.warning(
        "no run secret (%s or transport.secret_file) nor key files (--keys): messages are "
        "not authenticated, so anyone who can reach the endpoint can inject transitions "
        "or weights, or stop the run",
        ENV_VAR,
    )
    return True


def run_secret(secret_file: str = "") -> bytes | None:
    """The run's HMAC secret (`transport.secret_file`, else $DCLPP_SECRET), or None with one
    warning that messages go unauthenticated."""
    secret = load_secret(secret_file or None)
    if secret is None:
        warn_unauthenticated_once(logging.getLogger("dclpp"))
    return secret
