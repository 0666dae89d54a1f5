"""`dclpp-dist keys init DIR`: the key files of a run, one folder per host (`transport.key_files`)."""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "keys", help="make the key files that sign a run's messages (one folder per host)"
    )
    sub = p.add_subparsers(dest="keys_command", metavar="ACTION")
    sub.required = True
    init = sub.add_parser(
        "init",
        help="write a new key folder: DIR/learner for the learner's host, DIR/<host> for each "
        "actor host",
    )
    init.add_argument("dir", metavar="DIR", help="a new (or empty) folder")
    init.add_argument(
        "--actor-hosts",
        type=actor_hosts,
        default=["actor-1"],
        metavar="N|NAME,...",
        help="actor hosts to make keys for: a count (actor-1..actor-N) or comma-separated "
        "names (default 1); the learner's host always gets a key for its own actors",
    )
    init.set_defaults(handler=run_init)


def actor_hosts(text: str) -> list[str]:
    """`3` -> actor-1..actor-3; `a,b` -> [a, b]."""
    text = text.strip()
    if text.isascii() and text.isdigit():
        n = int(text)
        if not 0 <= n <= 1000:
            raise argparse.ArgumentTypeError(f"expected 0..1000 actor hosts, got {n}")
        return [f"actor-{i}" for i in range(1, n + 1)]
    names = [name.strip() for name in text.split(",")]
    if not all(names):
        raise argparse.ArgumentTypeError(f"expected a count or NAME,NAME..., got {text!r}")
    return names


def run_init(args) -> int:
    from pathlib import Path

    from dclpp_dist.transport.key_files import init_key_dir

    directory = Path(args.dir)
    folders = init_key_dir(directory, args.actor_hosts)
    learner, hosts = folders[0], folders[1:]
    print(f"wrote keys in {directory} (files 0600, folders 0700). Copy each folder to its host:")
    print(f"  {learner}/  -> the learner's host: dclpp-dist learner|train --keys {learner}")
    for host in hosts:
        print(f"  {host}/  -> actor host {host.name}: dclpp-dist actor --keys {host}")
    print(
        "Private keys (*.key) never leave their folder's host; drop an actor host by deleting "
        f"{learner}/actors/<host>.pub and restarting the learner."
    )
    return 0
