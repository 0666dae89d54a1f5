"""Every YAML file in configs/ loads, validates and says what it claims."""

from pathlib import Path

import pytest

from dclpp_dist.config import VARIANTS, Config, load_config

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.yaml")), ids=lambda p: p.name)
def test_config_file_loads_and_validates(path):
    assert load_config([path]).validate() == []


@pytest.mark.parametrize("variant", VARIANTS)
def test_one_file_per_variant(variant):
    assert load_config([CONFIGS / f"{variant}.yaml"]).observation.variant == variant


def test_scenario_file_is_the_papers_scenario():
    assert load_config([CONFIGS / "scenario.yaml"]).scenario == Config().scenario
