# ruff: noqa: RUF009 -- rng() builds range-checked dataclass fields, as in config.py
"""Training hyper-parameters (``config/training/*.yaml``), validated like the runtime config.

Units: seconds, metres, degrees where the key says ``_deg``. The reward
weights are the paper's (FACTS 1). Keys are documented in docs/training.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from swooper_rt.config import CONFIG_DIR, Vec3, convert, read_yaml, rng
from swooper_rt.control.contract import ActionScaling
from swooper_rt.frames import GRAVITY


@dataclass(frozen=True)
class RewardConfig:
    """Paper weights l1..l7 and the safety-violation penalty."""

    l1: float = rng(1.0, 0.0, 100.0)
    l2: float = rng(0.1, 0.0, 100.0)
    l3: float = rng(0.1, 0.0, 100.0)
    l4: float = rng(0.4, 0.0, 100.0)
    l5: float = rng(10.0, 1.0, 100.0)
    l6: float = rng(4.0, 0.0, 100.0)
    l7: float = rng(5.0, 0.0, 100.0)
    crash: float = rng(-10.0, -1000.0, 0.0)
    alive_bonus: float = rng(2.0, 0.0, 100.0)
    """Constant reward per step in flight (not in the paper: with only penalties per step,
    crashing early (-10) beats flying a 5 s episode, and PPO learns to crash)."""
    grasp_alive_bonus: float | None = rng(None, 0.0, 100.0)
    """Stage 2's alive bonus (None: ``alive_bonus``). Smaller than stage 1's: with 2 per
    step, holding off the table for the whole episode (about 720) outweighed the risk of
    a crash next to it, and stage 2 unlearned its first grasps."""
    precision_w: float = rng(0.0, 0.0, 100.0)
    """Weight of the precision term ``+ precision_w exp(-|p - p_d|^2 / precision_sigma_m^2)``
    per step (not in the paper; 0: off). The linear distance term is worth only ~0.1 per
    step at 12 cm, and stage 1 kept a fixed 12-13 cm offset from every target."""
    precision_sigma_m: float = rng(0.05, 0.001, 10.0)
    """Width (m) of the precision term."""
    yaw_precision_w: float = rng(0.0, 0.0, 100.0)
    """Weight of the yaw precision term ``+ yaw_precision_w exp(-e_yaw^2 / sigma^2)`` per
    step (not in the paper; 0: off). With the position precision term alone, stage 1
    reached 2 cm but settled at a constant 26 deg yaw error (the yaw term 1 - exp(l2 e^2)
    is worth only ~0.1 per step there)."""
    yaw_precision_sigma_deg: float = rng(20.0, 0.1, 180.0)
    """Width (deg) of the yaw precision term."""
    yaw_precision_ramp: tuple[float, float] = rng([0.0, 0.0], 0.0, 1.0)
    """Stage 1 only: fractions of the stage's steps between which the yaw precision weight
    rises linearly from 0 to ``yaw_precision_w`` (0 before; [0, 0]: full weight throughout).
    With the full weight from the start, stage 1 settled 12 cm off every target (yaw held);
    learning the position first and adding the yaw term later gave both."""
    grasp_precision_scale: float = rng(1.0, 0.0, 100.0)
    """Stage 2: factor on both precision weights (0: off). With the stage-1 weights
    (up to 5 per step at the target) hovering next to the object was worth more over an
    episode than the grasp reward, and stage 2 unlearned its first grasps."""
    table_contact: float = rng(-2.0, -1000.0, 0.0)
    """Penalty per step on the table (``grasp.contact_ends_episode: false`` only)."""
    hold_w: float = rng(0.0, 0.0, 100.0)
    """Reward per step while the fingers hold the object (not in the paper; 0: off). The
    mission's grasp detection wants the gripper closed on the object for
    ``grasp_confirm_s``; exploration's noise closes the fingers for a step and reopens
    them, so the detection's reward alone is found too rarely to teach holding."""
    grasp_speed_w: float = rng(0.0, 0.0, 10000.0)
    """Stage 2: reward per m/s of the drone's speed at the grasp event, up to
    ``grasp_speed_cap_mps`` (not in the paper; 0: off). Without it the PPO fine-tune of the
    cloned policy traded the expert's 1.2 m/s swoop for a 0.75 m/s one."""
    grasp_speed_cap_mps: float = rng(1.5, 0.1, 10.0)
    """Speed (m/s) above which the grasp-speed term pays no more."""
    swoop_speed_mps: float = rng(0.0, 0.0, 5.0)
    """Stage 2: the swoop's reference speed v_s (m/s) towards the grasp point before the
    grasp is detected (not in the paper; 0: off). Per step
    ``-swoop_w min(|v - v_s u|, v_s) / v_s``, u the unit vector from the drone to the grasp
    point: a tracker that stops at its target pays the most there."""
    swoop_w: float = rng(1.0, 0.0, 100.0)
    """Weight of the swoop-velocity term (its largest cost per step)."""
    fly_terms_in_grasp: bool = True
    """Stage 2 keeps the r_fly shaping terms (position, yaw, rates, smoothness) with r_grasp."""
    phase_rewards: bool = True
    """Stage 2 pays the phase rewards l5^i (false: the paper's r_phase ablation)."""
    instruction_penalty_only: bool = False
    """The gripper instruction ``l6 a_gp (0.5 - I)`` minus its maximum ``l6 / 2`` per step:
    it never pays, it only costs a gripper in the wrong state (false: the paper's term,
    which pays up to l6 / 2 per step for an open gripper before the approach gate, so
    hovering short of the object with the gripper open earned reward)."""
    close_within_m: float | None = None
    """Where the instruction turns from "open" to "closed": once the drone has come within
    this distance (m) of the grasp point (None: the paper's, the approach gate
    ``mission.d_dist_m``, 10 cm). Not in the paper: fingers closed at the 10 cm gate meet
    the object's back unless the drone is fast enough to cover the 10 cm in the servo's
    0.1 s (measured: 72-92 % knocks at 0.1-0.3 m/s)."""
    close_instruction: bool = True
    """The instruction's second half, "closed once the approach is done" (false: it ends
    at the approach gate, so after it only the grasp itself pays for closing; the gate is
    ``mission.d_dist_m`` (10 cm) from the grasp point, where fingers closed at a slow
    approach meet the object's back instead of its sides)."""


@dataclass(frozen=True)
class RandomizationConfig:
    """Domain randomisation, drawn per episode (uniform) unless noted."""

    enabled: bool = True
    mass_frac: float = rng(0.2, 0.0, 0.9)
    thrust_gain_frac: float = rng(0.15, 0.0, 0.9)
    latency_s: tuple[float, float] = rng([0.0, 0.04], 0.0, 0.2)
    """Command latency range (RC frame -> FC), s."""
    jitter_s: float = rng(0.005, 0.0, 0.03)
    """Control-period jitter: extra per-tick delay drawn in [0, jitter_s]."""
    mocap_noise_m: float = rng(0.001, 0.0, 0.05)
    """Position noise (1 sigma, m) of the state the policy sees."""
    velocity_noise_mps: float = rng(0.02, 0.0, 1.0)
    attitude_noise_rad: float = rng(0.003, 0.0, 0.2)
    gyro_noise_radps: float = rng(0.01, 0.0, 1.0)
    mocap_delay_s: tuple[float, float] = rng([0.0, 0.02], 0.0, 0.03)
    """Age of the state the policy sees (s)."""
    ote_gain_error_frac: float = rng(0.05, 0.0, 0.5)
    """Error of the runtime's thrust-gain estimate at hand-over (uniform +-)."""
    ote_tracking_s: float = rng(0.0, 0.0, 60.0)
    """Time constant (s) with which the runtime's thrust-gain estimate follows the true
    gain in flight, a held object's mass included, as its recursive least squares does
    with ``ote.forgetting_time_s`` (0: the hand-over error and the gain stay as they were
    at the start of the episode)."""


@dataclass(frozen=True)
class CurriculumConfig:
    """Yaw curriculum of stage 1: initial yaw error range widened as tracking becomes reliable
    (and of the grasp task when ``grasp.yaw_curriculum``: the object's yaw range, widened as
    missions succeed)."""

    start_deg: float = rng(0.0, 0.0, 180.0)
    step_deg: float = rng(15.0, 0.1, 180.0)
    max_deg: float = rng(90.0, 0.0, 180.0)
    window: int = rng(256, 1, 100000)
    """Episodes per evaluation window."""
    threshold: float = rng(0.7, 0.0, 1.0)
    """Fraction of tracked episodes in a window that widens the range."""
    track_s: float = rng(1.0, 0.0, 60.0)
    """An episode is tracked when it spent ``track_fraction`` of its last ``track_s`` within
    d_dist of the target (0: the final instant only) and did not crash."""
    track_fraction: float = rng(0.5, 0.0, 1.0)


@dataclass(frozen=True)
class FlyTaskConfig:
    """Stage 1: set-point flight from a hover to a random target (heading frame offsets)."""

    episode_s: float = rng(5.0, 0.5, 120.0)
    target_min_m: Vec3 = rng([-0.6, -1.0, -0.6], -5.0, 5.0)
    target_max_m: Vec3 = rng([1.6, 1.0, 0.5], -5.0, 5.0)
    start_pos_noise_m: float = rng(0.1, 0.0, 1.0)
    start_speed_mps: float = rng(0.15, 0.0, 2.0)


@dataclass(frozen=True)
class GraspTaskConfig:
    """Stage 2: object relative to the hover pose (heading frame), as Table I."""

    episode_s: float = rng(12.0, 1.0, 120.0)
    objects: tuple[str, ...] = ("foam_block", "cup", "rubber_toy", "pouch")
    """Objects (``config/objects`` names) each episode draws one of, uniformly: the
    paper's four (size, mass, shape)."""
    object_min_m: Vec3 = rng([0.6, -0.8, -0.45], -5.0, 5.0)
    object_max_m: Vec3 = rng([1.3, 0.8, -0.1], -5.0, 5.0)
    object_yaw_deg: float = rng(60.0, 0.0, 180.0)
    object_yaw_center_deg: float = rng(0.0, -180.0, 180.0)
    """Centre (deg, relative to the hover heading) of the object's yaw range +-
    ``object_yaw_deg``."""
    yaw_curriculum: bool = False
    """The object's yaw range (relative to the hover heading) follows the yaw curriculum
    (``curriculum:``, judged on mission successes) up to ``object_yaw_deg``: the
    from-scratch run's curriculum (true in its config)."""
    table_size_m: tuple[float, float] = rng([0.4, 0.4], 0.05, 5.0)
    start_pos_noise_m: float = rng(0.08, 0.0, 1.0)
    start_speed_mps: float = rng(0.1, 0.0, 2.0)
    near_start_frac: float = rng(0.0, 0.0, 1.0)
    """Fraction of episodes that start near the grasp point instead of the hand-over hover:
    behind it along the grasp heading, gripper open, facing the object."""
    near_start_m: tuple[float, float] = rng([0.1, 0.4], 0.0, 3.0)
    """Distance range (m) behind the grasp point (along -x of the grasp heading)."""
    near_start_up_m: float = rng(0.05, 0.0, 1.0)
    """Height above the grasp point, drawn in [0, near_start_up_m] (m)."""
    near_start_yaw_deg: float = rng(10.0, 0.0, 180.0)
    """Heading error from the grasp yaw, drawn uniform +- (deg)."""
    near_start_speed_mps: tuple[float, float] = rng([0.0, 0.0], 0.0, 3.0)
    """Speed range (m/s) of a near start, drawn uniform, along the line to the grasp point
    (the swoop's last metre; [0, 0]: a hover)."""
    bootstrap_mission_end: bool = False
    """Episodes that end by the mission (TERMINAL reached, or an approach/grasp/lift
    timeout) are bootstrapped like the time limit (``TimeLimit.truncated``: PPO adds the
    value of the last state) instead of being terminal. False: terminal, so that with
    positive per-step rewards (alive bonus, gripper instruction, precision terms) a grasp
    attempt that times out, and even a success, forfeits the rest of the episode, and
    stage 2 learned to hover short of the grasp point until the approach timeout."""
    grasp_timeout_s: float | None = rng(None, 0.1, 60.0)
    """Training's own grasp timeout (s from the approach gate to the detected grasp; None:
    the mission's ``mission.grasp_timeout_s``, 2 s). Shorter, a policy that stops at the
    grasp point before it closes runs out of time; the runtime keeps its own."""
    contact_ends_episode: bool = True
    """Touching the table or knocking the object ends the episode as a crash (``reward.crash``).
    False: a knock costs ``reward.crash`` once and the episode goes on (no grasp is possible
    any more); each step with a skid or finger below the table top over the table costs
    ``reward.table_contact``, so near-misses still teach."""


@dataclass(frozen=True)
class PpoConfig:
    """Stable-Baselines3 PPO settings of one stage (net 2x64 tanh fixed by the paper)."""

    total_steps: int = rng(2_000_000, 1, 10**10)
    learning_rate: float = rng(3e-4, 1e-7, 1.0)
    learning_rate_final: float | None = rng(None, 1e-7, 1.0)
    """Learning rate at the end of the stage, reached linearly from ``learning_rate``
    (None: constant)."""
    n_steps: int = rng(128, 8, 100000)
    batch_size: int = rng(4096, 8, 10**7)
    n_epochs: int = rng(5, 1, 100)
    gamma: float = rng(0.99, 0.5, 1.0)
    gae_lambda: float = rng(0.95, 0.5, 1.0)
    clip_range: float = rng(0.2, 0.01, 1.0)
    ent_coef: float = rng(0.0, 0.0, 1.0)
    vf_coef: float = rng(0.5, 0.0, 10.0)
    max_grad_norm: float = rng(0.5, 0.01, 100.0)
    log_std_init: float = rng(-0.5, -5.0, 2.0)
    target_kl: float | None = rng(None, 0.0, 10.0)
    gripper_log_std: float | None = rng(None, -5.0, 2.0)
    """Log std of the gripper action at the start of the stage (None: the starting policy's,
    or ``log_std_init``). Stage 1 does not reward the gripper, its log std shrinks with the
    others (to -2.5), and stage 2 then kept the gripper half closed from the start."""
    flight_log_std: float | None = rng(None, -5.0, 2.0)
    """Log std of the four flight actions at the start of the stage (None: the starting
    policy's, or ``log_std_init``; a stage that starts from another keeps that stage's
    learned log std, about -3.7 after stage 1, too little to explore another way to fly)."""
    log_std_final: float | None = rng(None, -5.0, 2.0)
    """Cap on the policy's log std at the end of the stage (None: no cap). The cap falls
    linearly over the stage from ``log_std_init`` (or the starting policy's log std, if
    lower) to this value; PPO's learned log std is clamped to it after every rollout."""


@dataclass(frozen=True)
class ActionScalingConfig:
    """The policy file's :class:`~swooper_rt.control.contract.ActionScaling` (SI)."""

    thrust_offset: float = rng(GRAVITY, 0.0, 50.0)
    thrust_scale: float = rng(GRAVITY, 0.1, 50.0)
    rate_scale: Vec3 = rng([3.0, 3.0, 2.0], 0.1, 30.0)
    """Body rates (rad/s, FLU) at action +-1."""


@dataclass(frozen=True)
class TrainingConfig:
    seed: int = rng(1, 0, 2**31 - 1)
    n_envs: int = rng(128, 1, 100000)
    physics_hz: float = rng(240.0, 60.0, 2000.0)
    control_hz: float = rng(30.0, 1.0, 500.0)
    config: str = "hil.yaml"
    """Runtime config (relative to config/) whose mission, safety, rates and airframe are used."""
    normalize_obs: bool = True
    mirror_symmetry: Literal["none", "y", "xy"] = "none"
    """Keep the policy symmetric under the y mirror (y -> -y), or both the x and the y
    mirror, while it trains (``training/symmetry.py``): zero roll, pitch and yaw rate in the
    states the mirrors leave unchanged, so no output bias holds a constant yaw or horizontal
    offset from the target (needs ``obs_scale``)."""
    obs_scale: tuple[float, ...] | None = None
    """Fixed observation normalisation: the 17 scales (the observation's units) the policy's
    input is divided by, mean 0 (None: VecNormalize's running mean and variance). Zero error
    then stays the network's zero input: with running statistics the hover at the target
    maps to the normalised offset ``-mean / std`` (docs/training.md)."""
    normalize_reward: bool = True
    checkpoint_every_steps: int = rng(1_000_000, 1000, 10**10)
    action: ActionScalingConfig = field(default_factory=ActionScalingConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    fly: FlyTaskConfig = field(default_factory=FlyTaskConfig)
    grasp: GraspTaskConfig = field(default_factory=GraspTaskConfig)
    stage1: PpoConfig = field(default_factory=PpoConfig)
    stage2: PpoConfig = field(default_factory=PpoConfig)
    scratch: PpoConfig = field(default_factory=PpoConfig)
    source: str = field(default="", metadata={"internal": True})


def check_obs_scale(cfg: TrainingConfig) -> None:
    """``obs_scale`` must hold one positive scale per observation value, and a mirror-
    symmetric policy needs it."""
    from swooper_rt.config import ConfigError
    from swooper_rt.control.contract import OBS_DIM

    sc = cfg.obs_scale
    file = Path(cfg.source).name if cfg.source else "training config"
    if sc is not None and (len(sc) != OBS_DIM or min(sc) <= 0.0):
        raise ConfigError(file, "obs_scale", f"expected {OBS_DIM} positive numbers")
    if cfg.mirror_symmetry != "none" and sc is None:
        raise ConfigError(
            file, "mirror_symmetry", "needs obs_scale (a running mean breaks the symmetry)"
        )


def action_scaling(cfg: TrainingConfig) -> ActionScaling:
    a = cfg.action
    return ActionScaling(a.thrust_offset, a.thrust_scale, tuple(a.rate_scale))  # type: ignore[arg-type]


def load_training_config(path: str | Path | None = None) -> TrainingConfig:
    """Load ``config/training/swooper.yaml`` (or ``path``); errors name file and key."""
    p = Path(path) if path is not None else CONFIG_DIR / "training" / "swooper.yaml"
    raw = read_yaml(p, p.name)
    cfg = convert(raw, TrainingConfig, p.name, "")
    cfg = TrainingConfig(**{**cfg.__dict__, "source": str(p.resolve())})
    check_obs_scale(cfg)
    return cfg
