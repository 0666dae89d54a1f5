"""Fig. 2's curves: the mean only where every seed has a point, and a legend that says what a
thick line is (one seed's line is no mean)."""

from dclpp_dist.evaluation.plots import (
    TITLE_WIDTH_CHARS,
    legend_label,
    mean_curve,
    plot_success_curves,
    wrapped_title,
)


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


def test_a_long_title_is_wrapped_to_fit_the_figure():
    # The dense scenario's title, which was cut off at both edges of the PNG on one line.
    title = (
        "Success on the validation tasks (the dense scenario (configs/scenario_dense.yaml: "
        "min_start_goal_distance_m=8))"
    )
    lines = wrapped_title(title).split("\n")
    assert len(lines) == 2 and all(len(line) <= TITLE_WIDTH_CHARS for line in lines)
    assert " ".join(lines) == title
    assert wrapped_title("Success") == "Success"
