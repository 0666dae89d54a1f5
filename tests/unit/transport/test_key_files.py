"""`dclpp-dist keys init`: one folder per host, private files 0600 in 0700 folders, each role
loads what it needs, and every bad input is one error line."""

from __future__ import annotations

import os
import stat

import pytest

from dclpp_dist.cli import main
from dclpp_dist.errors import UserError
from dclpp_dist.transport.auth import fingerprint
from dclpp_dist.transport.key_files import init_key_dir, load_credentials, run_credentials


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_init_writes_one_folder_per_host_with_safe_permissions(tmp_path):
    old = os.umask(0)  # the modes must not depend on the umask
    try:
        folders = init_key_dir(tmp_path / "k", ["gpu-a", "gpu-b"])
    finally:
        os.umask(old)
    root = tmp_path / "k"
    assert [f.name for f in folders] == ["learner", "gpu-a", "gpu-b"]
    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())
    assert files == [
        "gpu-a/actor.key",
        "gpu-a/learner.pub",
        "gpu-b/actor.key",
        "gpu-b/learner.pub",
        "learner/actor.key",
        "learner/actors/gpu-a.pub",
        "learner/actors/gpu-b.pub",
        "learner/actors/local.pub",
        "learner/learner.key",
        "learner/learner.pub",
    ]
    for path in root.rglob("*"):
        assert mode(path) == (0o700 if path.is_dir() else 0o600), path
    assert mode(root) == 0o700
    assert b"PRIVATE KEY" in (root / "gpu-a/actor.key").read_bytes()


def test_each_role_loads_its_own_keys_and_they_fit_together(tmp_path):
    init_key_dir(tmp_path / "k", ["a"])
    learner = load_credentials(tmp_path / "k/learner", "learner")
    host = load_credentials(tmp_path / "k/a", "actor")
    local = load_credentials(tmp_path / "k/learner", "actor")  # `train`'s own actors
    assert host.learner_public_key == local.learner_public_key == learner.learner_public_key
    assert fingerprint(learner.learner_public_key) == learner.sender
    accepted = learner.actor_verifier().senders
    assert {host.sender, local.sender} == accepted and learner.sender not in accepted
    assert host.private_key != local.private_key != learner.private_key


@pytest.mark.parametrize(
    "setup,role,message",
    [
        (lambda d: None, "actor", "no such folder"),
        (lambda d: d.mkdir(), "actor", "key file not found"),
        (lambda d: (d.mkdir(), (d / "actor.key").write_text("junk")), "actor", "not an unenc"),
        (lambda d: (d.mkdir(), (d / "learner.key").mkdir()), "learner", "not a regular file"),
    ],
)
def test_a_bad_key_folder_is_one_user_error(tmp_path, setup, role, message):
    setup(tmp_path / "h")
    with pytest.raises(UserError, match=message):
        load_credentials(tmp_path / "h", role)


def test_mixed_up_files_are_refused(tmp_path):
    init_key_dir(tmp_path / "k", ["a"])
    learner_dir, host = tmp_path / "k/learner", tmp_path / "k/a"
    (host / "learner.pub").unlink()
    os.link(host / "actor.key", host / "learner.pub")  # a private key where the public belongs
    with pytest.raises(UserError, match="not a PEM public key"):
        load_credentials(host, "actor")
    (learner_dir / "learner.pub").unlink()
    (learner_dir / "actors/a.pub").rename(learner_dir / "learner.pub")
    with pytest.raises(UserError, match="is not the public key of"):
        load_credentials(learner_dir, "learner")
    for pub in (learner_dir / "actors").glob("*.pub"):
        pub.unlink()
    (learner_dir / "learner.pub").unlink()
    with pytest.raises(UserError, match="no actor host"):
        load_credentials(learner_dir, "learner")


def test_keys_and_a_run_secret_exclude_each_other(tmp_path, monkeypatch):
    init_key_dir(tmp_path / "k", [])
    monkeypatch.setenv("DCLPP_SECRET", "0123456789abcdef0123456789abcdef")
    with pytest.raises(UserError, match="exclude each other"):
        run_credentials("learner", str(tmp_path / "k/learner"))
    monkeypatch.delenv("DCLPP_SECRET")
    assert run_credentials("learner", str(tmp_path / "k/learner")).mode == "keys"


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--actor-hosts", "a b"], "actor host name 'a b'"),
        (["--actor-hosts", "a,a"], "distinct"),
        (["--actor-hosts", "learner"], "reserved"),
        (["--actor-hosts", "a,,b"], "expected a count"),
    ],
)
def test_keys_init_reports_bad_input_in_one_line(tmp_path, capsys, argv, message):
    try:
        code = main(["keys", "init", str(tmp_path / "k"), *argv])
    except SystemExit as exc:  # argparse's usage errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_keys_init_says_which_folder_goes_where_and_never_overwrites(tmp_path, capsys):
    assert main(["keys", "init", str(tmp_path / "k"), "--actor-hosts", "2"]) == 0
    out = capsys.readouterr().out
    assert "actor-1/  -> actor host actor-1: dclpp-dist actor --keys" in out
    assert "learner/  -> the learner's host" in out
    before = (tmp_path / "k/learner/learner.key").read_bytes()
    assert main(["keys", "init", str(tmp_path / "k")]) == 2
    err = capsys.readouterr().err
    assert "not an empty folder" in err and len(err.strip().splitlines()) == 1
    assert (tmp_path / "k/learner/learner.key").read_bytes() == before
    (tmp_path / "file").write_text("x")
    assert main(["keys", "init", str(tmp_path / "file")]) == 2


def test_init_makes_the_missing_parent_folders(tmp_path):
    init_key_dir(tmp_path / "new" / "keys", ["b"])
    assert mode(tmp_path / "new" / "keys") == 0o700
    assert (tmp_path / "new" / "keys" / "b" / "actor.key").is_file()
