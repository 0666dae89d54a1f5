"""`bench soak`'s growth arithmetic and its argument checks (the run itself: integration)."""

import subprocess
import sys

import pytest

from dclpp_dist.benchmarks.soak import growth


def _sample(rss_mb, replay_mb, anon_mb):
    kb = 1024
    return dict(
        pid=7,
        rss_kb=rss_mb * kb,
        rss_anon_kb=anon_mb * kb,
        rss_file_kb=(rss_mb - anon_mb) * kb,
        peak_rss_kb=rss_mb * kb,
        replay_expected_kb=replay_mb * kb,
        mapped_resident_kb=replay_mb * kb,
    )


def test_growth_subtracts_the_replay_pages():
    # 40 MB more resident, all of it replay: no growth once the replay is accounted for.
    out = growth(_sample(400, 10, 290), _sample(440, 50, 290), minutes=1.0)
    assert out["growth_pct"] == 10.0
    assert out["growth_pct_replay_adjusted"] == 0.0
    assert out["growth_pct_minus_replay_resident"] == 0.0
    assert out["growth_pct_replay_adjusted_per_30_min"] == 0.0


def test_growth_shows_a_leak_beside_the_replay():
    # 30 MB of heap on top of 40 MB of replay: 30 / 390 = 7.7 % once the replay is subtracted.
    out = growth(_sample(400, 10, 290), _sample(470, 50, 320), minutes=2.0)
    assert out["growth_pct_replay_adjusted"] == pytest.approx(7.692, abs=1e-3)
    assert out["growth_pct_replay_adjusted_per_30_min"] == pytest.approx(115.38, abs=0.01)
    assert out["anon_growth_pct"] == pytest.approx(10.345, abs=1e-3)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--minutes", "0.5", "--warmup-s", "30"], "leaves nothing to measure"),
        (["--minutes", "1", "--warmup-s", "-1"], "expected seconds"),
        (["--minutes", "0"], "expected minutes"),
    ],
)
def test_bad_soak_arguments_get_one_clear_line(args, message):
    proc = subprocess.run(
        [sys.executable, "-m", "dclpp_dist", "bench", "soak", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and "Traceback" not in proc.stderr
