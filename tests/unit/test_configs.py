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


def test_each_b0_arm_changes_only_its_own_option():
    default = load_config([CONFIGS / "b0.yaml"])
    floor = load_config([CONFIGS / "b0_floor.yaml"])
    paper = load_config([CONFIGS / "b0.yaml", CONFIGS / "paper_exact.yaml"])
    clip = load_config([CONFIGS / "b0_gradclip.yaml"])
    assert default.model.reciprocal_floor_m == 0.01 and default.sac.critic_max_grad_norm == 0
    assert floor == default  # the floor became the default; the file stays for old commands
    assert paper.model.reciprocal_floor_m == 1e-8 and paper.sac == default.sac
    assert clip.sac.critic_max_grad_norm == 1000.0 and clip.model == paper.model
    assert clip.observation == paper.observation == default.observation


def test_paper_exact_profile_equals_its_config_file_and_combines_with_a_variant():
    from dclpp_dist.cli import make_parser
    from dclpp_dist.commands.runflags import config_from_run_flags

    def train_cfg(*argv):
        return config_from_run_flags(make_parser().parse_args(["train", *argv]))

    by_flag = train_cfg("--profile", "paper-exact", "--variant", "e3")
    by_file = train_cfg("--config", str(CONFIGS / "paper_exact.yaml"), "--variant", "e3")
    assert by_flag == by_file
    assert by_flag.model.reciprocal_floor_m == 1e-8 and by_flag.observation.variant == "e3"
    assert train_cfg().model.reciprocal_floor_m == 0.01
    assert train_cfg("--profile", "default") == train_cfg()
    # An explicit --set wins wherever it stands.
    for argv in (
        ("--set", "model.reciprocal_floor_m=0.05", "--profile", "paper-exact"),
        ("--profile", "paper-exact", "--set", "model.reciprocal_floor_m=0.05"),
    ):
        assert train_cfg(*argv).model.reciprocal_floor_m == 0.05
