"""Obstacle density: shoelace area, perimeter, Cauchy-Crofton mean free path."""

import math

import numpy as np
import pytest

from dclpp_dist.config import Config
from dclpp_dist.sim.density import field_density, polygon_area_perimeter, scenario_density


def test_unit_square_and_fine_circle():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert polygon_area_perimeter(square) == pytest.approx((1.0, 4.0))
    t = np.linspace(0, 2 * math.pi, 2000, endpoint=False)
    circle = np.column_stack((0.5 * np.cos(t), 0.5 * np.sin(t)))
    area, perimeter = polygon_area_perimeter(circle)
    assert area == pytest.approx(math.pi * 0.25, rel=1e-5)
    assert perimeter == pytest.approx(math.pi, rel=1e-5)


def test_field_density_by_hand():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    d = field_density(10.0, [square, square + 3])
    assert d["area_fraction"] == pytest.approx(2 / 100)
    assert d["mean_free_path_m"] == pytest.approx(math.pi * 98 / 8)
    assert field_density(10.0, [])["mean_free_path_m"] == math.inf


def test_more_obstacles_make_a_denser_field():
    sparse = scenario_density(Config().scenario, n_tasks=5)
    import dataclasses

    dense = scenario_density(
        dataclasses.replace(Config().scenario, n_obstacles=40, n_obstacles_consider_robot=12),
        n_tasks=5,
    )
    assert 0 < sparse["area_fraction"] < dense["area_fraction"] < 1
    assert dense["mean_free_path_m"] < sparse["mean_free_path_m"]
