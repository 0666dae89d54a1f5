"""Fig. 2's curves: the mean only where every seed has a point, and a legend that says what a
thick line is (one seed's line is no mean)."""

from dclpp_dist.evaluation.plots import legend_label, mean_curve, plot_success_curves


def test_the_mean_is_drawn_only_at_the_steps_every_seed_evaluated():
    a = [(10_000, 10.0), (20_000, 40.0), (30_000, 60.0)]
    b = [(10_000, 30.0), (20_000, 50.0)]  # a seed one checkpoint behind
    assert mean_curve([a, b]) == [(10_000, 20.0), (20_000, 45.0)]
    assert mean_curve([a]) == a and mean_curve([]) == []


def test_a_one_seed_legend_does_not_say_mean():
    assert legend_label("Range (E3)", 1) == "Range (E3) (1 seed)"
    assert legend_label("Range (E3)", 3) == "Range (E3) (mean of 3 seeds)"


def test_the_png_is_written(tmp_path):
    curves = {"e3": {1: [(10_000, 10.0), (20_000, 40.0)]}}
    out = plot_success_curves(curves, tmp_path / "sub" / "curves.png", {"e3": "Range (E3)"})
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
