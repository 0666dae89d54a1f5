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


def test_each_b0_cure_changes_only_its_own_option():
    faithful = load_config([CONFIGS / "b0.yaml"])
    floor = load_config([CONFIGS / "b0_floor.yaml"])
    clip = load_config([CONFIGS / "b0_gradclip.yaml"])
    assert faithful.model.reciprocal_floor_m == 1e-8 and faithful.sac.critic_max_grad_norm == 0
    assert floor.model.reciprocal_floor_m == 0.01 and floor.sac == faithful.sac
    assert clip.sac.critic_max_grad_norm == 1000.0 and clip.model == faithful.model
    assert clip.observation == floor.observation == faithful.observation
