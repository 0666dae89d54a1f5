import pytest

from dclpp_dist.config import Config, load_config, parse_override
from dclpp_dist.errors import UserError


def test_defaults_are_the_papers_and_valid():
    c = Config()
    assert c.validate() == []
    assert (c.sac.gamma, c.sac.actor_lr, c.sac.critic_lr, c.sac.batch_size) == (
        0.99,
        1e-4,
        1e-4,
        100,
    )
    assert c.sac.entropy_coef == 0.01 and c.replay.capacity == 2_000_000
    assert c.run.env_steps == 200_000 and c.run.warmup_episodes == 101
    assert c.run.checkpoint_every_env_steps == 10_000
    assert (c.scenario.robot_half_length_m, c.scenario.robot_half_width_m) == (0.30, 0.25)
    assert c.scenario.lidar_beams == 540 and c.observation.n_bins == 90


def test_set_overrides_coerce_types():
    c = load_config(
        [], ["sac.batch_size=256", "observation.variant=g2", "scenario.speed_limits_mps=[1,2]"]
    )
    assert c.sac.batch_size == 256 and c.observation.variant == "g2"
    assert c.scenario.speed_limits_mps == (1.0, 2.0)


@pytest.mark.parametrize(
    "text",
    [
        "nosuch.key=1",
        "sac.nosuch=1",
        "sac.batch_size=abc",
        "sac",
        "sac.batch_size=1.5",
        # YAML reads these as booleans; a bool must not pass for a number (it would be 1.0)
        "sac.gamma=yes",
        "sac.gamma=true",
        "model.reciprocal_floor_m=off",
    ],
)
def test_bad_overrides_are_user_errors(text):
    with pytest.raises(UserError):
        load_config([], [text])


def test_validate_collects_every_error():
    c = load_config([], ["sac.batch_size=-1", "run.actors=0", "observation.variant=zz"])
    errors = c.validate()
    assert len(errors) == 3
    with pytest.raises(UserError, match="batch_size"):
        c.checked()


def test_yaml_file(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("sac:\n  batch_size: 64\nrun:\n  seed: 3\n")
    c = load_config([p])
    assert c.sac.batch_size == 64 and c.run.seed == 3
    with pytest.raises(UserError, match="not found"):
        load_config([tmp_path / "missing.yaml"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("sac: [1, 2\n")
    with pytest.raises(UserError, match="YAML"):
        load_config([bad])


def test_parse_override():
    assert parse_override("run.seed=7") == {"run": {"seed": 7}}


def test_a_stored_config_with_the_retired_utd_tolerance_still_loads():
    from dclpp_dist.config import Config, config_from_dict

    stored = Config().to_dict()
    del stored["replay"]["utd_error_buffer_updates"]
    stored["replay"]["utd_tolerance"] = 0.2  # written by runs before the absolute buffer
    cfg = config_from_dict(stored)
    assert cfg.replay.utd_error_buffer_updates == Config().replay.utd_error_buffer_updates


def test_transport_waits_default_above_the_lease_and_the_control_period():
    t = Config().transport
    # Above Zenoh's 10 s lease (a shorter partition loses nothing), far below the 600 s that
    # froze actors for 10 min after a partition that outlived the lease.
    assert 10_000 < t.wait_before_close_ms <= 30_000
    assert t.learner_silent_s == 2.0
    errors = load_config([], ["transport.learner_silent_s=0.5"]).validate()
    assert errors == [
        "transport.learner_silent_s must be >= 1.0 (the learner sends control "
        "every 0.5 s; less would pause actors between two)"
    ]


def test_the_transport_config_file_carries_the_defaults():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    assert load_config([root / "configs" / "transport.yaml"]).transport == Config().transport
