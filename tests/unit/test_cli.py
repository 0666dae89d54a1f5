import subprocess
import sys


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "dclpp_dist", *args], capture_output=True, text=True, timeout=120
    )


def test_help_lists_commands():
    r = run_cli("--help")
    assert r.returncode == 0 and "bench" in r.stdout


def test_unknown_command_is_one_line_exit_2():
    r = run_cli("no-such-command")
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
