"""Run configuration: frozen dataclasses, one per concern, loaded from YAML and `--set` overrides.

`load_config(files, overrides)` builds a `Config`; `Config.validate()` collects every problem at
once so that a user sees all mistakes before anything starts. Unknown keys are errors.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from dclpp_dist.errors import UserError

VARIANTS = ("e3", "b0", "b0_prec", "f1", "g2")
VARIANT_CHANNELS = {"e3": 3, "b0": 3, "b0_prec": 3, "f1": 4, "g2": 6}
"""Raw point-feature channels C of each variant's `(n_bins, C)` observation."""
STATE_DIM = 8
"""Length of the state vector s of eq. (2)."""


@dataclass(frozen=True)
class ScenarioConfig:
    """The paper's IR-SIM scenario (§IV-A)."""

    world_size_m: float = 20.0
    """Side of the square world [m]."""
    step_time_s: float = 0.1
    """Simulation, control and scanning interval [s] (10 Hz)."""
    max_steps: int = 400
    """Episode step limit; reaching it is `truncated`."""
    robot_half_length_m: float = 0.30
    """Rectangle half extent along body x, `a` in eq. (4) [m]."""
    robot_half_width_m: float = 0.25
    """Rectangle half extent along body y, `b` in eq. (4) [m]."""
    v_max_mps: float = 1.0
    """Linear speed limit; v is in [0, v_max] [m/s]."""
    omega_max_radps: float = math.pi
    """Angular speed limit; omega is in [-omega_max, omega_max] [rad/s]."""
    accel_v_min_mps2: float = 0.5
    """Lower end of the per-episode linear acceleration limit draw [m/s^2]."""
    accel_v_max_mps2: float = 5.0
    """Upper end of the per-episode linear acceleration limit draw [m/s^2]."""
    accel_omega_min_radps2: float = math.pi / 6
    """Lower end of the per-episode angular acceleration limit draw [rad/s^2]."""
    accel_omega_max_radps2: float = 2 * math.pi
    """Upper end of the per-episode angular acceleration limit draw [rad/s^2]."""
    n_obstacles: int = 20
    """Number of RVO obstacles."""
    n_obstacles_consider_robot: int = 12
    """How many of the obstacles treat the robot as an RVO neighbour."""
    speed_limits_mps: tuple[float, ...] = (1.0, 2.0, 3.0)
    """Preferred-speed limits L a task draws from [m/s]."""
    min_start_goal_distance_m: float = 2.0
    """Minimum start-to-goal distance [m]."""
    max_start_goal_distance_m: float = 0.0
    """Maximum start-to-goal distance [m]; 0 means unbounded (the paper)."""
    min_start_clearance_m: float = 0.5
    """Minimum initial clearance between the robot and any obstacle [m]."""
    goal_threshold_m: float = 0.2
    """Arrival radius around the goal [m]."""
    lidar_beams: int = 540
    """Number of LiDAR beams over 360 degrees."""
    lidar_range_min_m: float = 0.02
    """Minimum valid LiDAR range [m]."""
    lidar_range_max_m: float = 15.0
    """Maximum LiDAR range [m]."""
    range_noise_uniform_m: float = 0.01
    """Half width of the uniform range noise term [m]."""
    range_noise_relative_std: float = 0.01
    """Gaussian range noise standard deviation as a fraction of the clean range."""


@dataclass(frozen=True)
class ObservationConfig:
    """Observation variant and pooling (§III-B, §III-C)."""

    variant: str = "b0"
    """One of e3, b0, b0_prec, f1, g2."""
    n_bins: int = 90
    """Number of contiguous angular bins the beams are pooled into."""
    pooling_rule: str = "range"
    """`range` (the paper's: min original range wins) or `clearance`."""


@dataclass(frozen=True)
class ModelConfig:
    """Policy and critic networks (§III-D)."""

    encoder_channels: tuple[int, ...] = (32, 64, 128)
    """Widths of the shared 1x1 point layers."""
    hidden_width: int = 128
    """Width of the fully connected layers after pooling."""
    n_hidden_layers: int = 4
    """Number of fully connected layers after pooling."""
    n_mixture_components: int = 4
    """Gaussian mixture components of the actor."""
    motion_warmup_updates: int = 30_000
    """SAC updates over which the motion factor lambda rises linearly 0 -> 1."""
    log_std_min: float = -5.0
    """Lower clamp of each mixture component's log standard deviation (pre-tanh units)."""
    log_std_max: float = 2.0
    """Upper clamp of each mixture component's log standard deviation (pre-tanh units)."""
    reciprocal_floor_m: float = 0.01
    """Epsilon of eq. (5), the floor of d + alpha [m]. 0.01 by default, for every variant: with
    the paper's 1e-8 a return inside the footprint gives dphi/dalpha = -1e16 and the critic's
    Adam state for alpha overflows within a few hundred updates (results/README.md). The
    paper's value is the `paper-exact` profile (`--profile paper-exact`)."""


@dataclass(frozen=True)
class SACConfig:
    """SAC update rule (§IV-A)."""

    gamma: float = 0.99
    """Discount."""
    actor_lr: float = 1e-4
    """Actor learning rate."""
    critic_lr: float = 1e-4
    """Critic learning rate."""
    batch_size: int = 100
    """Transitions per update."""
    entropy_coef: float = 0.01
    """Fixed entropy coefficient (alpha in SAC; not learned)."""
    tau: float = 0.005
    """Target network soft-update rate."""
    utd_ratio: float = 1.0
    """Target SAC updates per inserted environment transition."""
    device: str = "cpu"
    """Torch device of the learner (cpu, cuda, cuda:1, ...)."""
    threads: int = 0
    """Torch intra-op threads of the learner (0: the CPUs minus one per local actor, >= 1)."""
    compile: bool = False
    """torch.compile the SAC update (first updates are slow while it compiles)."""
    cudagraphs: bool = False
    """On CUDA, capture the SAC update in a CUDA graph (`graph_capture.GraphedUpdate`)."""
    critic_max_grad_norm: float = 0.0
    """Clip the critic's gradient to this total L2 norm before its Adam step (0: off, the paper's
    rule). A candidate cure for faithful B0's collapse (results/README.md); healthy critics here
    show window-largest norms near 200 (median), rarely above 3,000. A gradient whose norm
    overflows to inf is scaled to zero, as torch's clip_grad_norm_ does."""


@dataclass(frozen=True)
class ReplayConfig:
    """Replay buffer."""

    capacity: int = 2_000_000
    """Transitions kept (memory-mapped on disk under the run directory)."""
    utd_error_buffer_updates: int = 100
    """Absolute band around the target updates (sac.utd_ratio x env steps) before anyone waits
    [updates]; about one chunk per actor (Reverb's error_buffer)."""
    prefetch_batches: int = 0
    """Batches sampled ahead by background threads (0: none; worth it when the learner is on CUDA)."""
    device_storage: bool = False
    """Keep the replay in the learner's device memory (TorchRL LazyTensorStorage, ~2.2 KB per b0
    transition: 2M = 4.4 GB) instead of memory-mapped files; samples are then already there."""


@dataclass(frozen=True)
class TransportConfig:
    """Zenoh transport between learner and actors."""

    listen: str = "tcp/127.0.0.1:7447"
    """Endpoint the learner listens on."""
    connect: str = "tcp/127.0.0.1:7447"
    """Endpoint actors (and `status`) connect to."""
    zenoh_config: str = ""
    """Optional Zenoh JSON5 config file passed through (TLS, auth, routers)."""
    secret_file: str = ""
    """Optional file holding the run secret that authenticates messages (else $DCLPP_SECRET)."""
    keys_dir: str = ""
    """Optional folder of this host's key files (`dclpp-dist keys init`, flag `--keys`): the
    learner signs with its Ed25519 key, each actor host with its own; excludes a run secret."""
    chunk_transitions: int = 50
    """Transitions per message an actor sends."""
    weights_every_updates: int = 200
    """Publish weights after this many updates..."""
    weights_every_s: float = 2.0
    """...or after this many seconds, whichever comes first."""
    wait_before_close_ms: int = 20_000
    """How long a reliable put waits for room in a stalled link before Zenoh closes it [ms].

    Longer than Zenoh's lease (10 s), so a partition shorter than the lease loses nothing. It is
    also how long an actor stays frozen after one that outlived the lease: Zenoh cannot close a
    link, nor the actor reconnect, while a put waits on it (600 s froze actors for 10 min).
    Stalls of a busy learner do not need it: actors wait after `learner_silent_s` of silence."""
    learner_silent_s: float = 2.0
    """An actor stops collecting while no control message came for this long [s]; the learner
    sends one every 0.5 s from its loop, so a checkpoint or a partition silences it."""
    status_every_s: float = 1.0
    """Status message period [s]."""
    linger_s: float = 60.0
    """After the run's last step the learner stays this long at most [s], repeating its final
    control and answering `run/finished`, so that an actor that was reconnecting, restarting or
    partitioned at the end still hears it; it leaves earlier once every actor it knew said so."""
    ingest_thread: bool = False
    """Decode received chunks on a learner thread of their own. Off by default: under one GIL the
    thread slowed the updates more than decoding on the training thread between them does
    (pinned learner, 10,000 t/s fleet: 0.75-0.78 x alone with the thread, 0.83-0.92 without)."""
    transitions_queue_bytes: int = 64 * 2**20
    """Byte budget of the learner's queue of received chunks [bytes]; when full, actors' puts
    wait (backpressure). 64 MiB holds ~600 chunks of 50 b0 transitions (~110 kB each)."""


@dataclass(frozen=True)
class RunConfig:
    """A training run."""

    env_steps: int = 200_000
    """Environment steps of the whole run."""
    actors: int = 2
    """Local actor processes (`train`)."""
    seed: int = 1
    """Training seed; actor k uses seed + k for its task stream."""
    warmup_episodes: int = 101
    """Episodes, counted over the whole run, driven by the PID expert."""
    checkpoint_every_env_steps: int = 10_000
    """Checkpoint period in environment steps."""
    run_dir: str = "runs/default"
    """Directory of checkpoints, logs and the replay buffer."""
    run_id: str = "default"
    """Zenoh key prefix of this run: dclpp/<run_id>/..."""
    logger: str = "csv"
    """Scalar logger: csv or tensorboard."""
    stop_on_nonfinite: bool = True
    """Stop the run (keeping the last good checkpoint) when a loss, parameter, gradient or
    optimiser state becomes non-finite; false lets a run go on (to observe a collapse)."""


@dataclass(frozen=True)
class Config:
    """Everything a run needs, one section per concern."""

    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    sac: SACConfig = field(default_factory=SACConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    transport: TransportConfig = field(default_factory=TransportConfig)
    run: RunConfig = field(default_factory=RunConfig)

    def validate(self) -> list[str]:
        """Every problem with this config, as one line each (empty when valid)."""
        errors: list[str] = []

        def check(ok: bool, message: str) -> None:
            if not ok:
                errors.append(message)

        s, o, m, sac, r, t, run = (
            self.scenario,
            self.observation,
            self.model,
            self.sac,
            self.replay,
            self.transport,
            self.run,
        )
        check(s.world_size_m > 0, "scenario.world_size_m must be > 0")
        check(s.step_time_s > 0, "scenario.step_time_s must be > 0")
        check(s.max_steps >= 1, "scenario.max_steps must be >= 1")
        check(
            s.robot_half_length_m > 0 and s.robot_half_width_m > 0,
            "scenario robot half extents must be > 0",
        )
        check(s.v_max_mps > 0 and s.omega_max_radps > 0, "scenario speed limits must be > 0")
        check(
            0 < s.accel_v_min_mps2 <= s.accel_v_max_mps2,
            "scenario.accel_v_min_mps2 must be in (0, accel_v_max_mps2]",
        )
        check(
            0 < s.accel_omega_min_radps2 <= s.accel_omega_max_radps2,
            "scenario.accel_omega_min_radps2 must be in (0, accel_omega_max_radps2]",
        )
        check(s.n_obstacles >= 0, "scenario.n_obstacles must be >= 0")
        check(
            0 <= s.n_obstacles_consider_robot <= s.n_obstacles,
            "scenario.n_obstacles_consider_robot must be in [0, n_obstacles]",
        )
        check(
            len(s.speed_limits_mps) >= 1 and all(v >= 0 for v in s.speed_limits_mps),
            "scenario.speed_limits_mps must be a non-empty list of speeds >= 0",
        )
        check(s.min_start_goal_distance_m >= 0, "scenario.min_start_goal_distance_m must be >= 0")
        check(
            s.max_start_goal_distance_m == 0
            or s.max_start_goal_distance_m >= s.min_start_goal_distance_m,
            "scenario.max_start_goal_distance_m must be 0 or >= min_start_goal_distance_m",
        )
        check(s.goal_threshold_m > 0, "scenario.goal_threshold_m must be > 0")
        check(
            s.lidar_beams >= o.n_bins and s.lidar_beams % max(o.n_bins, 1) == 0,
            "scenario.lidar_beams must be a positive multiple of observation.n_bins",
        )
        check(
            0 <= s.lidar_range_min_m < s.lidar_range_max_m,
            "scenario lidar range must satisfy 0 <= range_min < range_max",
        )
        check(
            s.range_noise_uniform_m >= 0 and s.range_noise_relative_std >= 0,
            "scenario range noise must be >= 0",
        )
        check(
            o.variant in VARIANTS,
            f"observation.variant must be one of {', '.join(VARIANTS)} (got {o.variant!r})",
        )
        check(o.n_bins >= 1, "observation.n_bins must be >= 1")
        check(
            o.pooling_rule in ("range", "clearance"),
            "observation.pooling_rule must be 'range' or 'clearance'",
        )
        check(
            len(m.encoder_channels) >= 1 and all(c >= 1 for c in m.encoder_channels),
            "model.encoder_channels must be positive widths",
        )
        check(m.hidden_width >= 1 and m.n_hidden_layers >= 1, "model hidden sizes must be >= 1")
        check(m.n_mixture_components >= 1, "model.n_mixture_components must be >= 1")
        check(m.motion_warmup_updates >= 0, "model.motion_warmup_updates must be >= 0")
        check(0 < m.reciprocal_floor_m <= 1.0, "model.reciprocal_floor_m must be in (0, 1] m")
        check(0 <= sac.gamma <= 1, "sac.gamma must be in [0, 1]")
        check(sac.actor_lr > 0 and sac.critic_lr > 0, "sac learning rates must be > 0")
        check(sac.batch_size >= 1, "sac.batch_size must be >= 1")
        check(sac.entropy_coef >= 0, "sac.entropy_coef must be >= 0")
        check(0 < sac.tau <= 1, "sac.tau must be in (0, 1]")
        check(sac.utd_ratio > 0, "sac.utd_ratio must be > 0")
        check(sac.critic_max_grad_norm >= 0, "sac.critic_max_grad_norm must be >= 0 (0: off)")
        check(sac.threads >= 0, "sac.threads must be >= 0 (0: automatic)")
        check(
            sac.device == "cpu" or sac.device.startswith("cuda") or sac.device == "mps",
            f"sac.device must be cpu, cuda[:N] or mps (got {sac.device!r})",
        )
        check(r.capacity >= sac.batch_size, "replay.capacity must be >= sac.batch_size")
        check(r.utd_error_buffer_updates >= 1, "replay.utd_error_buffer_updates must be >= 1")
        check(t.chunk_transitions >= 1, "transport.chunk_transitions must be >= 1")
        check(t.weights_every_updates >= 1, "transport.weights_every_updates must be >= 1")
        check(t.weights_every_s > 0, "transport.weights_every_s must be > 0")
        check(t.linger_s >= 0, "transport.linger_s must be >= 0")
        check(t.wait_before_close_ms >= 1000, "transport.wait_before_close_ms must be >= 1000")
        check(
            t.transitions_queue_bytes >= 2**20, "transport.transitions_queue_bytes must be >= 1 MiB"
        )
        check(
            t.learner_silent_s >= 1.0,
            "transport.learner_silent_s must be >= 1.0 (the "
            "learner sends control every 0.5 s; less would pause actors between two)",
        )
        check(
            t.status_every_s > 0 and t.status_every_s <= 1.0,
            "transport.status_every_s must be in (0, 1]",
        )
        check(
            not (t.keys_dir and t.secret_file),
            "transport.keys_dir and transport.secret_file exclude each other: set one",
        )
        check(
            t.zenoh_config == "" or Path(t.zenoh_config).is_file(),
            f"transport.zenoh_config: no such file {t.zenoh_config!r}",
        )
        check(run.env_steps >= 1, "run.env_steps must be >= 1")
        check(run.actors >= 1, "run.actors must be >= 1")
        check(run.warmup_episodes >= 0, "run.warmup_episodes must be >= 0")
        check(run.checkpoint_every_env_steps >= 1, "run.checkpoint_every_env_steps must be >= 1")
        check(
            bool(run.run_id) and all(ch.isalnum() or ch in "-_" for ch in run.run_id),
            "run.run_id must be non-empty letters, digits, '-' or '_'",
        )
        check(run.logger in ("csv", "tensorboard"), "run.logger must be 'csv' or 'tensorboard'")
        return errors

    def checked(self) -> Config:
        """This config, or a UserError listing every problem."""
        errors = self.validate()
        if errors:
            raise UserError("invalid configuration: " + "; ".join(errors))
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    """`value` converted to the field type `annotation`, or a UserError."""
    origin = typing.get_origin(annotation)
    if origin is tuple:
        (item_type, *_rest) = typing.get_args(annotation)
        if isinstance(value, str):
            value = yaml.safe_load(value) if value.strip().startswith("[") else value.split(",")
        if not isinstance(value, (list, tuple)):
            raise UserError(f"{where}: expected a list, got {value!r}")
        return tuple(_coerce(v, item_type, where) for v in value)
    if annotation is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
        raise UserError(f"{where}: expected true or false, got {value!r}")
    if annotation is int:
        if isinstance(value, bool):
            raise UserError(f"{where}: expected an integer, got {value!r}")
        try:
            if isinstance(value, str):
                value = value.replace("_", "")
            as_float = float(value)
        except (TypeError, ValueError):
            raise UserError(f"{where}: expected an integer, got {value!r}") from None
        if not as_float.is_integer():
            raise UserError(f"{where}: expected an integer, got {value!r}")
        return int(as_float)
    if annotation is float:
        # YAML reads yes/no/on/off as booleans, and float(True) is 1.0: never a number here.
        if isinstance(value, bool):
            raise UserError(f"{where}: expected a number, got {value!r}")
        try:
            result = float(value)
        except (TypeError, ValueError):
            raise UserError(f"{where}: expected a number, got {value!r}") from None
        if not math.isfinite(result):
            raise UserError(f"{where}: expected a finite number, got {value!r}")
        return result
    if annotation is str:
        if not isinstance(value, (str, int, float)):
            raise UserError(f"{where}: expected a string, got {value!r}")
        return str(value)
    return value


def _section_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def apply_dict(config: Config, data: dict[str, Any], source: str) -> Config:
    """`config` with the sections and keys of `data` replaced; unknown keys are UserErrors."""
    if not isinstance(data, dict):
        raise UserError(f"{source}: expected a mapping of sections, got {type(data).__name__}")
    top_types = _section_types(Config)
    changes: dict[str, Any] = {}
    for section_name, section_data in data.items():
        if section_name not in top_types:
            known = ", ".join(top_types)
            raise UserError(f"{source}: unknown section {section_name!r} (known: {known})")
        if not isinstance(section_data, dict):
            raise UserError(f"{source}: section {section_name!r} must be a mapping")
        section_cls = top_types[section_name]
        section = changes.get(section_name, getattr(config, section_name))
        field_types = _section_types(section_cls)
        updates = {}
        for key, value in section_data.items():
            if key not in field_types:
                raise UserError(
                    f"{source}: unknown key {section_name}.{key} (known: {', '.join(field_types)})"
                )
            updates[key] = _coerce(value, field_types[key], f"{source}: {section_name}.{key}")
        changes[section_name] = replace(section, **updates)
    return replace(config, **changes)


def parse_override(text: str) -> dict[str, Any]:
    """`section.key=value` as a nested dict; the value is read as a YAML scalar or list."""
    if "=" not in text:
        raise UserError(f"--set {text!r}: expected section.key=value")
    path, raw = text.split("=", 1)
    parts = path.strip().split(".")
    if len(parts) != 2 or not all(parts):
        raise UserError(f"--set {text!r}: expected section.key=value (e.g. sac.batch_size=256)")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return {parts[0]: {parts[1]: value}}


def read_yaml(path: str | Path) -> dict[str, Any]:
    """A YAML config file as a dict, or a UserError naming the file."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"config file not found: {p}")
    try:
        data = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as exc:
        raise UserError(f"{p}: not valid YAML ({str(exc).splitlines()[0]})") from None
    return data


def load_config(
    files: list[str | Path] = (), overrides: list[str] = (), base: Config | None = None
) -> Config:
    """Defaults, then each YAML file in order, then each `section.key=value` override."""
    config = base or Config()
    for f in files:
        config = apply_dict(config, read_yaml(f), str(f))
    for text in overrides:
        config = apply_dict(config, parse_override(text), f"--set {text}")
    return config


PROFILES: dict[str, tuple[str, ...]] = {
    "default": (),
    "paper-exact": ("model.reciprocal_floor_m=1e-8",),
}
"""Named settings a run starts from (`--profile NAME`), as `--set` overrides applied before the
user's own. `default` trains stably (eq. 5 floored at 1 cm); `paper-exact` is the paper's
eq. 5 with epsilon = 1e-8, which can stop a B0 run non-finite in its PID warm start (add
`--set run.stop_on_nonfinite=false` to watch it go on). `configs/paper_exact.yaml` holds the same."""


RETIRED_KEYS = {"replay": ("utd_tolerance",)}
"""Keys older runs stored that no longer exist; dropped from stored configs so they resume."""


def without_retired_keys(data: dict[str, Any]) -> dict[str, Any]:
    """A stored config dict without RETIRED_KEYS (the relative UTD tolerance became a buffer)."""
    out = dict(data)
    for section, keys in RETIRED_KEYS.items():
        if isinstance(out.get(section), dict):
            out[section] = {k: v for k, v in out[section].items() if k not in keys}
    return out


def config_from_dict(data: dict[str, Any]) -> Config:
    """A Config rebuilt from `Config.to_dict()` output (e.g. stored in a checkpoint)."""
    return apply_dict(Config(), without_retired_keys(data), "stored config")
