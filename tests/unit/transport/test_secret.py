"""Run secret: environment variable, secret file, refusals and the one-time warning."""

import logging
import os

import pytest

from dclpp_dist.config import TransportConfig
from dclpp_dist.errors import UserError
from dclpp_dist.transport import secret as secret_mod
from dclpp_dist.transport.secret import ENV_VAR, load_secret, warn_unauthenticated_once

GOOD = "0123456789abcdef0123456789abcdef"


def write(path, text, mode=0o600):
    path.write_text(text)
    os.chmod(path, mode)
    return str(path)


def test_nothing_configured_is_none():
    assert load_secret(None, environ={}) is None
    assert load_secret("", environ={"OTHER": "x"}) is None


def test_from_environment_stripped():
    assert load_secret(None, environ={ENV_VAR: f"  {GOOD}\n"}) == GOOD.encode()


def test_from_file_stripped(tmp_path):
    path = write(tmp_path / "s", GOOD + "\n")
    assert load_secret(path, environ={}) == GOOD.encode()


def test_file_and_environment_must_agree(tmp_path):
    path = write(tmp_path / "s", GOOD)
    assert load_secret(path, environ={ENV_VAR: GOOD}) == GOOD.encode()
    with pytest.raises(UserError, match="different secrets"):
        load_secret(path, environ={ENV_VAR: GOOD + "x"})


@pytest.mark.parametrize("content", ["", "\n", "  \t\n"])
def test_empty_file_is_refused(tmp_path, content):
    with pytest.raises(UserError, match="is empty"):
        load_secret(write(tmp_path / "s", content), environ={})


def test_empty_environment_variable_is_refused():
    with pytest.raises(UserError, match="set but empty"):
        load_secret(None, environ={ENV_VAR: " "})


def test_missing_file_and_directory_are_refused(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_secret(str(tmp_path / "nope"), environ={})
    with pytest.raises(UserError, match="not a regular file"):
        load_secret(str(tmp_path), environ={})


def test_oversized_file_is_refused(tmp_path):
    with pytest.raises(UserError, match="longer than"):
        load_secret(write(tmp_path / "s", "x" * (secret_mod.MAX_SECRET_BYTES + 1)), environ={})


def test_readable_by_others_warns_but_loads(tmp_path, caplog):
    path = write(tmp_path / "s", GOOD, mode=0o644)
    with caplog.at_level(logging.WARNING, logger="dclpp.secret"):
        assert load_secret(path, environ={}) == GOOD.encode()
    assert "readable by group or others" in caplog.text
    caplog.clear()
    os.chmod(path, 0o600)
    with caplog.at_level(logging.WARNING, logger="dclpp.secret"):
        load_secret(path, environ={})
    assert caplog.text == ""


def test_short_secret_warns(caplog):
    with caplog.at_level(logging.WARNING, logger="dclpp.secret"):
        assert load_secret(None, environ={ENV_VAR: "short"}) == b"short"
    assert "only 5 bytes" in caplog.text


def test_unauthenticated_warning_is_logged_once_per_process(monkeypatch, caplog):
    monkeypatch.setattr(secret_mod, "_warned", False)
    log = logging.getLogger("dclpp.test_secret")
    with caplog.at_level(logging.WARNING, logger="dclpp.test_secret"):
        assert warn_unauthenticated_once(log) is True
        assert warn_unauthenticated_once(log) is False
        assert warn_unauthenticated_once(logging.getLogger("dclpp.other")) is False
    records = [r for r in caplog.records if "not authenticated" in r.getMessage()]
    assert len(records) == 1 and ENV_VAR in records[0].getMessage()


def test_transport_config_has_a_secret_file_field():
    assert TransportConfig().secret_file == ""
