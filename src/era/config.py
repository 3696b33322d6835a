"""Every default of the project, in one place (DESIGN.md §1–6).

Each config is a frozen dataclass; ``__post_init__`` refuses out-of-range values with a
:class:`~era.errors.ConfigError` that names the field. Units: metres, seconds, m/s.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from .errors import ConfigError

#: Intruder type codes ``c`` of the event vector.
DRONE, BIRD, STATIC = 0, 1, 2
INTRUDER_TYPES = {"drone": DRONE, "bird": BIRD, "static": STATIC}

#: Per-step outcome codes.
SAFE, WARNING, COLLISION = 0, 1, 2

#: Hard ceiling on intruder slots per environment (the curriculum keeps at most 25 active).
INTRUDER_CAP = 25

EVENT_DIM = 13

#: Largest magnitude an observation may hold (m, m/s). Anything beyond is not a physical scene
#: and is refused: it would also overflow float32 inside the encoder.
MAX_MAGNITUDE = 1e6


def _positive(cfg: Any, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ConfigError(name, value, "a finite number > 0")


def _non_negative(cfg: Any, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ConfigError(name, value, "a finite number >= 0")


def _integer(cfg: Any, minimum: int, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= minimum):
            raise ConfigError(name, value, f"an integer >= {minimum}")


def _range(cfg: Any, name: str, lo: float = 0.0, hi: float = math.inf, positive: bool = True) -> None:
    value = getattr(cfg, name)
    ok = (
        isinstance(value, tuple)
        and len(value) == 2
        and all(isinstance(v, (int, float)) and math.isfinite(v) for v in value)
        and lo <= value[0] <= value[1] <= hi
        and (not positive or value[0] > 0 or lo < 0)
    )
    if not ok:
        raise ConfigError(name, value, f"a pair (low, high) with {lo} <= low <= high <= {hi}")


def _vector3(cfg: Any, name: str) -> None:
    value = getattr(cfg, name)
    if not (
        isinstance(value, tuple)
        and len(value) == 3
        and all(isinstance(v, (int, float)) and math.isfinite(v) for v in value)
    ):
        raise ConfigError(name, value, "three finite numbers")


def _probabilities(cfg: Any, name: str, n: int) -> None:
    value = getattr(cfg, name)
    ok = (
        isinstance(value, tuple)
        and len(value) == n
        and all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in value)
        and abs(sum(value) - 1.0) < 1e-6
    )
    if not ok:
        raise ConfigError(name, value, f"{n} non-negative probabilities summing to 1")


@dataclass(frozen=True)
class WorldConfig:
    """The vectorised sphere world (DESIGN §1)."""

    dt: float = 0.05
    """Physics step (s)."""
    start: tuple[float, float, float] = (0.0, 0.0, 1.5)
    """Default ego start (m)."""
    goal: tuple[float, float, float] = (50.0, 20.0, 5.0)
    """Default goal (m)."""
    ego_radius: float = 0.25
    """Ego sphere radius (m)."""
    v_max: float = 5.0
    """Commanded speed is clipped to this norm (m/s)."""
    a_max: float = 10.0
    """Acceleration limit of the velocity-tracking ego (m/s^2)."""
    intruder_radius: tuple[float, float, float] = (0.30, 0.15, 0.30)
    """Radius of a drone, bird and static intruder (m), indexed by type code."""
    goal_radius: float = 2.0
    """The goal is reached when the ego centre is this close (m)."""
    warning_distance: float = 1.0
    """A step is a warning when the min surface distance is below this (m), the paper's Fig. 6 line."""
    max_intruders: int = INTRUDER_CAP
    """Intruder slots per environment."""

    def __post_init__(self) -> None:
        _positive(self, "dt", "ego_radius", "v_max", "a_max", "goal_radius", "warning_distance")
        _vector3(self, "start")
        _vector3(self, "goal")
        _vector3(self, "intruder_radius")
        if min(self.intruder_radius) <= 0:
            raise ConfigError("intruder_radius", self.intruder_radius, "three radii > 0")
        if not (isinstance(self.max_intruders, int) and 0 <= self.max_intruders <= INTRUDER_CAP):
            raise ConfigError("max_intruders", self.max_intruders, f"an integer in [0, {INTRUDER_CAP}]")


@dataclass(frozen=True)
class EventConfig:
    """Event extraction and triggers (DESIGN §2)."""

    sensing_radius: float = 5.0
    """Distance trigger: intruders whose centre is closer than this enter the event list (m)."""
    semantic_trigger: str = "none"
    """Extra trigger OR-ed with the distance one: ``none`` or ``closing`` (a collision-course
    intruder beyond the sensing radius)."""
    closing_horizon: float = 1.5
    """``closing`` trigger: time to closest approach below this (s) ..."""
    closing_miss: float = 1.5
    """... with a predicted centre miss distance below this (m) ..."""
    closing_range: float = 12.0
    """... and a centre distance below this (m)."""

    def __post_init__(self) -> None:
        _positive(self, "sensing_radius", "closing_horizon", "closing_range")
        _non_negative(self, "closing_miss")
        if self.semantic_trigger not in ("none", "closing"):
            raise ConfigError("semantic_trigger", self.semantic_trigger, "'none' or 'closing'")


@dataclass(frozen=True)
class NominalConfig:
    """The goal-directed base velocity that residual actions are added to (DESIGN §3)."""

    gain: float = 3.0
    """Attraction speed toward the goal (m/s)."""
    slowdown_radius: float = 3.0
    """Inside this distance to the goal the attraction shrinks linearly (m)."""

    def __post_init__(self) -> None:
        _positive(self, "gain", "slowdown_radius")


@dataclass(frozen=True)
class VPFConfig:
    """The virtual-potential-field teacher (DESIGN §4.1; the authors' gains)."""

    nominal: NominalConfig = field(default_factory=NominalConfig)
    repulsion_gain: float = 15.0
    """Repulsion magnitude ``gain / d^2`` from each intruder within range (d: centre distance)."""
    sensing_radius: float = 5.0
    """Intruders farther than this repel nothing (m)."""
    min_distance: float = 0.05
    """Centre distances are floored here so the repulsion stays finite (m)."""
    tangential_gain: float = 0.6
    """Tangential push, as a fraction of the repulsion, applied on a dead-lock."""
    deadlock_speed: float = 1.0
    """A dead-lock: the command's component across the nearest threat's bearing is below this (m/s)."""
    v_max: float = 5.0
    """Command speed limit (m/s)."""

    def __post_init__(self) -> None:
        _positive(self, "repulsion_gain", "sensing_radius", "min_distance", "v_max")
        _non_negative(self, "tangential_gain", "deadlock_speed")


@dataclass(frozen=True)
class ExpertSpawnerConfig:
    """Intruders for the expert demonstrations (DESIGN §4.2): few, ahead, intercepting."""

    max_active: int = 5
    spawn_distance: tuple[float, float] = (7.0, 12.0)
    """Spawn distance from the ego (m)."""
    cone_deg: float = 35.0
    """Spawn bearing within this half-angle of the goal direction (deg)."""
    speed: tuple[float, float] = (1.0, 3.0)
    """Intruder speed (m/s)."""
    aim_noise: float = 1.0
    """Std of the random offset of the intercept aim point (m)."""
    type_probs: tuple[float, float, float] = (0.6, 0.2, 0.2)
    """Probability of drone, bird, static."""
    bird_amplitude: tuple[float, float] = (0.2, 0.8)
    """Lateral oscillation amplitude of birds (m)."""
    bird_frequency: tuple[float, float] = (0.3, 1.0)
    """Lateral oscillation frequency of birds (Hz)."""
    pass_margin: float = 1.0
    """An intruder this far behind the ego (along the goal direction) is passed and respawned (m)."""
    despawn_distance: float = 20.0
    """An intruder farther than this is respawned (m)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.max_active, int) and 0 <= self.max_active <= INTRUDER_CAP):
            raise ConfigError("max_active", self.max_active, f"an integer in [0, {INTRUDER_CAP}]")
        _range(self, "spawn_distance")
        _range(self, "speed", positive=False)
        _range(self, "bird_amplitude", positive=False)
        _range(self, "bird_frequency", positive=False)
        _probabilities(self, "type_probs", 3)
        _positive(self, "despawn_distance")
        _non_negative(self, "aim_noise", "pass_margin", "cone_deg")


#: Curriculum profiles: name -> (active intruders, default difficulty). DESIGN §5 / §6.
PROFILES: dict[str, tuple[int, float]] = {
    "easy": (6, 0.2),
    "medium": (10, 0.5),
    "hard": (16, 0.7),
    "extreme": (22, 0.9),
}

ENCOUNTER_MODES = ("collision-course", "near-miss", "crossing", "multi-conflict")


@dataclass(frozen=True)
class CurriculumConfig:
    """The adversarial curriculum spawner (DESIGN §5)."""

    profile: str = "medium"
    """``easy`` / ``medium`` / ``hard`` / ``extreme``: sets the active count and default difficulty."""
    active: int | None = None
    """Active intruders kept alive; ``None`` takes the profile's (6/10/16/22)."""
    difficulty: float | None = None
    """Difficulty in [0, 1]; ``None`` takes the profile's default."""
    ttc: tuple[float, float] = (2.5, 0.25)
    """Time to collision at difficulty 0 and 1 (s)."""
    clearance: tuple[float, float] = (3.0, 0.3)
    """Intended surface clearance of near-miss/crossing encounters at difficulty 0 and 1 (m)."""
    jitter: float = 0.15
    """Relative uniform jitter on the sampled time to collision and clearance."""
    speed: tuple[float, float] = (5.0, 8.0)
    """Intruder approach speed (m/s)."""
    mode_probs: tuple[float, float, float, float] = (0.3, 0.3, 0.25, 0.15)
    """Probability of collision-course, near-miss, crossing, multi-conflict encounters."""
    multi_size: tuple[int, int] = (2, 3)
    """Intruders in one multi-conflict encounter."""
    type_probs: tuple[float, float, float] = (0.6, 0.25, 0.15)
    """Probability of drone, bird, static."""
    bird_amplitude: tuple[float, float] = (0.2, 0.6)
    bird_frequency: tuple[float, float] = (0.3, 1.0)
    frontal_yaw_deg: float = 60.0
    """Collision-course / near-miss intruders come from within this yaw of straight ahead (deg)."""
    pitch_deg: float = 15.0
    """Approach directions tilt by at most this pitch (deg)."""
    nominal_speed: float = 3.0
    """Ego speed assumed when placing static obstacles while the ego is slow (m/s)."""
    min_spawn_distance: float = 1.0
    """No intruder spawns with its centre closer to the ego than this (m)."""
    spawn_interval: float = 0.05
    """At least this long between two encounters spawned in one environment (s)."""
    max_age: float = 8.0
    """Intruders older than this are recycled (s)."""
    despawn_distance: float = 12.0
    """Receding intruders farther than this are recycled (m)."""

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ConfigError("profile", self.profile, f"one of {', '.join(PROFILES)}")
        if self.active is not None and not (isinstance(self.active, int) and 0 <= self.active <= INTRUDER_CAP):
            raise ConfigError("active", self.active, f"an integer in [0, {INTRUDER_CAP}]")
        if self.difficulty is not None and not (
            isinstance(self.difficulty, (int, float)) and 0.0 <= self.difficulty <= 1.0
        ):
            raise ConfigError("difficulty", self.difficulty, "a number in [0, 1]")
        for name in ("ttc", "clearance"):
            value = getattr(self, name)
            if not (isinstance(value, tuple) and len(value) == 2 and all(
                isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in value
            )):
                raise ConfigError(name, value, "a pair (at difficulty 0, at difficulty 1) of numbers > 0")
        _range(self, "speed")
        _range(self, "bird_amplitude", positive=False)
        _range(self, "bird_frequency", positive=False)
        _probabilities(self, "mode_probs", 4)
        _probabilities(self, "type_probs", 3)
        lo, hi = self.multi_size if isinstance(self.multi_size, tuple) and len(self.multi_size) == 2 else (0, -1)
        if not (isinstance(lo, int) and isinstance(hi, int) and 2 <= lo <= hi <= 5):
            raise ConfigError("multi_size", self.multi_size, "a pair of integers 2 <= low <= high <= 5")
        if not (0 <= self.jitter < 1):
            raise ConfigError("jitter", self.jitter, "a number in [0, 1)")
        _positive(self, "nominal_speed", "spawn_interval", "max_age", "despawn_distance")
        _non_negative(self, "frontal_yaw_deg", "pitch_deg", "min_spawn_distance")

    @property
    def active_count(self) -> int:
        return PROFILES[self.profile][0] if self.active is None else self.active

    @property
    def default_difficulty(self) -> float:
        return PROFILES[self.profile][1] if self.difficulty is None else float(self.difficulty)


@dataclass(frozen=True)
class RewardConfig:
    """Per-step reward shaping (DESIGN §5; the first four are the authors')."""

    progress_gain: float = 0.1
    """Times the decrease of goal distance, on safe steps."""
    clear_bonus: float = 0.5
    """When nothing is in range."""
    collision_penalty: float = 10.0
    """Subtracted on a collision step."""
    goal_bonus: float = 100.0
    """Added on the step the goal is reached."""

    def __post_init__(self) -> None:
        _non_negative(self, "progress_gain", "clear_bonus", "collision_penalty", "goal_bonus")


@dataclass(frozen=True)
class DatasetConfig:
    """The expert demonstration set (DESIGN §4.2)."""

    episodes: int = 50
    max_steps: int = 1000
    seed: int = 0
    world: WorldConfig = field(default_factory=WorldConfig)
    events: EventConfig = field(default_factory=EventConfig)
    spawner: ExpertSpawnerConfig = field(default_factory=ExpertSpawnerConfig)
    teacher: VPFConfig = field(default_factory=VPFConfig)

    def __post_init__(self) -> None:
        _integer(self, 1, "episodes", "max_steps")
        _integer(self, 0, "seed")


@dataclass(frozen=True)
class GoalSamplingConfig:
    """Seeded benchmark goals: the default goal rotated about the start (DESIGN §6)."""

    yaw_deg: float = 30.0
    """Uniform yaw in ±this (deg)."""
    altitude_jitter: float = 2.0
    """Uniform altitude offset in ±this (m)."""

    def __post_init__(self) -> None:
        _non_negative(self, "yaw_deg", "altitude_jitter")


@dataclass(frozen=True)
class BenchConfig:
    """The benchmark protocol (DESIGN §6)."""

    blocks: tuple[str, ...] = ("medium", "extreme")
    episodes: int = 10
    max_steps: int = 2000
    seed: int = 0
    workers: int = 0
    """Worker processes; 0 uses every core."""
    world: WorldConfig = field(default_factory=WorldConfig)
    events: EventConfig = field(default_factory=EventConfig)
    goals: GoalSamplingConfig = field(default_factory=GoalSamplingConfig)

    def __post_init__(self) -> None:
        if not self.blocks:
            raise ConfigError("blocks", self.blocks, "at least one block")
        for block in self.blocks:
            if block not in PROFILES:
                raise ConfigError("blocks", block, f"one of {', '.join(PROFILES)}")
        _integer(self, 1, "episodes", "max_steps")
        _integer(self, 0, "seed")
        _integer(self, 0, "workers")


INDEX_KINDS = ("exact", "faiss-flat", "hnsw", "ivf", "ivf-pq", "sq-fp16", "auto")


@dataclass(frozen=True)
class IndexConfig:
    """Approximate retrieval indexes behind the bank's one ``search`` (FAISS)."""

    auto_threshold: int = 50000
    """``auto``: exact search below this bank size, HNSW from it on."""
    hnsw_m: int = 32
    hnsw_ef_construction: int = 40
    hnsw_ef_search: int = 64
    ivf_nlist: int = 1024
    """Inverted lists (capped at size/39 for small banks)."""
    ivf_nprobe: int = 16
    pq_m: int = 16
    """IVF-PQ: sub-quantizers (must divide the latent dimension) ..."""
    pq_bits: int = 8
    rerank_factor: int = 4
    """... and exact re-ranking of this many times k candidates."""
    threads: int = 1
    """FAISS OpenMP threads (single queries are fastest on one)."""
    recall_floor: float | None = None
    """If set, an index is checked when built (recall@5 on 256 perturbed bank latents) ..."""
    fallback_to_exact: bool = False
    """... and one below the floor is refused, or, if this is true, replaced by exact search."""

    def __post_init__(self) -> None:
        if self.recall_floor is not None and not (0.0 <= self.recall_floor <= 1.0):
            raise ConfigError("recall_floor", self.recall_floor, "a recall in [0, 1]")
        _integer(self, 1, "auto_threshold", "hnsw_m", "hnsw_ef_construction", "hnsw_ef_search", "ivf_nlist",
                 "ivf_nprobe", "pq_m", "pq_bits", "rerank_factor", "threads")


@dataclass(frozen=True)
class ERAConfig:
    """The deployed ERA pipeline: retrieve, filter, fuse (DESIGN §4.5–8)."""

    k: int = 5
    """Candidates retrieved per decision."""
    tau: float = 0.1
    """Temperature of ``softmax(−d²/τ + log ρ)`` (the authors' value) ..."""
    tau_from_bank: bool = False
    """... or, if true, the median squared nearest-neighbour distance within the bank (stored)."""
    cws: bool = True
    """Clustered weighted selection; false gives the plain weighted mean ("w/o CWS")."""
    cws_threshold: float = 0.8
    """Cosine similarity that puts two actions in one cluster."""
    stability_filter: bool = True
    """Reject candidates with ΔV ≥ 0 (false accepts every candidate)."""
    backend: str = "auto"
    """Retrieval: ``exact`` (NumPy), ``faiss-flat``, ``hnsw``, ``ivf``, ``ivf-pq`` (exact re-ranking),
    ``sq-fp16`` (float16 codes), or ``auto`` (exact below ``index.auto_threshold``, else HNSW)."""
    index: IndexConfig = field(default_factory=IndexConfig)
    nominal: NominalConfig = field(default_factory=NominalConfig)
    v_max: float = 5.0

    def __post_init__(self) -> None:
        _integer(self, 1, "k")
        _positive(self, "tau", "v_max")
        if not (-1.0 <= self.cws_threshold <= 1.0):
            raise ConfigError("cws_threshold", self.cws_threshold, "a cosine in [-1, 1]")
        if self.backend not in INDEX_KINDS:
            raise ConfigError("backend", self.backend, f"one of {', '.join(INDEX_KINDS)}")


@dataclass(frozen=True)
class PretrainConfig:
    """Encoder pretraining ``λ_m L_metric + λ_i L_imitation`` and the offline bank (DESIGN §4.3–6)."""

    epochs: int = 30
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 0.0
    hidden: int = 128
    latent_dim: int = 128
    lambda_metric: float = 1.0
    lambda_imitation: float = 1.0
    holdout: float = 0.1
    """Fraction of episodes held out for validation."""
    seed: int = 0
    threads: int = 2
    """Torch intra-op threads (fixed, so runs repeat exactly)."""
    dphys_nearest: int = 3
    """D_phys compares the nearest this many intruders of each list ..."""
    dphys_radius: float = 5.0
    """... with proximity ``1 − d/radius`` (m) ..."""
    dphys_speed_scale: float = 5.0
    """... relative velocities divided by this (m/s) ..."""
    dphys_context_weight: float = 0.5
    """... and the ego velocity / goal direction terms weighted by this."""
    ridge: float = 1e-3
    """Ridge factor (times the sample count) of the Ψ, Γ fit."""
    era: ERAConfig = field(default_factory=ERAConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    events: EventConfig = field(default_factory=EventConfig)

    def __post_init__(self) -> None:
        _integer(self, 1, "epochs", "batch_size", "hidden", "latent_dim", "threads", "dphys_nearest")
        _integer(self, 0, "seed")
        _positive(self, "lr", "dphys_radius", "dphys_speed_scale", "ridge")
        _non_negative(self, "weight_decay", "lambda_metric", "lambda_imitation", "dphys_context_weight")
        if not (0.0 < self.holdout < 1.0):
            raise ConfigError("holdout", self.holdout, "a fraction in (0, 1)")


@dataclass(frozen=True)
class RefineConfig:
    """Online refinement under the adversarial curriculum (DESIGN §5)."""

    episodes: int = 700
    save_every: int = 100
    seed: int = 0
    max_steps: int = 1000
    """Step limit of a refinement episode."""
    warning_factor: float = 0.5
    """Reliability of the entries used for a warning step is multiplied by this ..."""
    collision_factor: float = 0.01
    """... and by this for a collision step (the authors' factors) ..."""
    rho_min: float = 1e-3
    """... floored here."""
    blame_steps: int = 0
    """Also blame the entries used in this many steps before the bad one."""
    growth_horizon: int = 5
    """H: an executed (z, a) is appended once it and the next H − 1 steps ended safe."""
    merge_distance2: float = 1e-3
    """A new entry within this squared latent distance of an existing one ..."""
    merge_action: float = 0.1
    """... whose action differs by less than this (m/s) is merged into it (not appended)."""
    capacity: int | None = None
    """Bank capacity; when full, a new entry replaces the one ``replacement`` picks."""
    replacement: str = "nearest"
    """``nearest`` (the entry closest to the new one: the most redundant once it arrives; best in
    our comparison), ``least-reliable`` (lowest ρ, the oldest among equals) or ``fifo`` (the oldest)."""
    use_rphys: bool = True
    """Update Ψ from observed transitions (false: the paper's "w/o R_phys" ablation)."""
    psi_window: int = 20000
    """Ψ is refit on the most recent this many engaged transitions ..."""
    psi_ridge: float = 1e-2
    """... shrunk toward the current Ψ by this (times the sample count)."""
    ramp_steps: int = 60000
    """The sigmoid's midpoint is at half this many env steps."""
    schedule_sharpness: float = 10.0
    difficulty_base: float = 0.05
    difficulty_gain: float = 0.85
    success_gain: float = 0.2
    """Difficulty = clip(base + gain·sigmoid(sharpness·(steps/ramp − 0.5)) + success_gain·recent success, 0, 1)."""
    recent_window: int = 10
    """Recent success = mean safe-step rate of this many last episodes."""
    profile_edges: tuple[float, float, float] = (0.25, 0.5, 0.75)
    """Difficulty below these picks easy / medium / hard, above the last extreme (6/10/16/22 intruders)."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    events: EventConfig = field(default_factory=EventConfig)
    goals: GoalSamplingConfig = field(default_factory=GoalSamplingConfig)

    def __post_init__(self) -> None:
        _integer(self, 0, "episodes", "seed", "blame_steps")
        _integer(self, 1, "save_every", "max_steps", "psi_window", "ramp_steps", "recent_window")
        _integer(self, 2, "growth_horizon")
        if self.episodes and self.save_every > self.episodes:
            raise ConfigError("save_every", self.save_every, f"at most the run's {self.episodes} episodes")
        for name in ("warning_factor", "collision_factor", "rho_min"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v <= 1):
                raise ConfigError(name, v, "a number in (0, 1]")
        _non_negative(self, "merge_distance2", "merge_action", "psi_ridge", "difficulty_base", "difficulty_gain",
                      "success_gain", "schedule_sharpness")
        if self.capacity is not None:
            _integer(self, 1, "capacity")
        if self.replacement not in ("least-reliable", "fifo", "nearest"):
            raise ConfigError("replacement", self.replacement, "'least-reliable', 'fifo' or 'nearest'")
        e = self.profile_edges
        if not (isinstance(e, tuple) and len(e) == 3 and 0 <= e[0] <= e[1] <= e[2] <= 1):
            raise ConfigError("profile_edges", e, "three increasing difficulties in [0, 1]")


@dataclass(frozen=True)
class BCConfig:
    """BC training settings."""

    nearest: int = 8
    """Events in the fixed-width observation."""
    goal_range: float | None = 10.0
    """Goal offsets in the observation are shortened to this length (m); None keeps them raw."""
    hidden: tuple[int, ...] = (256, 256)
    epochs: int = 30
    batch_size: int = 512
    lr: float = 1e-3
    holdout: float = 0.1
    seed: int = 0
    threads: int = 2
    fraction: float = 1.0
    """Share of the expert episodes used (the paper's 25 % / 50 % rows)."""

    def __post_init__(self) -> None:
        _integer(self, 1, "nearest", "epochs", "batch_size", "threads")
        _integer(self, 0, "seed")
        _positive(self, "lr")
        if not (0.0 < self.fraction <= 1.0):
            raise ConfigError("fraction", self.fraction, "a value in (0, 1]")
        if not (0.0 < self.holdout < 1.0):
            raise ConfigError("holdout", self.holdout, "a fraction in (0, 1)")



#: ~1 hour on 2 cores at the throughput measured here (see README).
DEFAULT_PPO_TIMESTEPS = 2_500_000


@dataclass(frozen=True)
class PPOConfig:
    timesteps: int = DEFAULT_PPO_TIMESTEPS
    n_envs: int = 4
    nearest: int = 8
    goal_range: float | None = 10.0
    max_steps: int = 1000
    """Episode length in training."""
    n_steps: int = 1024
    batch_size: int = 256
    n_epochs: int = 10
    lr: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    ent_coef: float = 0.0
    hidden: tuple[int, ...] = (256, 256)
    eval_every: int = 100_000
    eval_episodes: int = 5
    checkpoint_every: int = 250_000
    seed: int = 0

    def __post_init__(self) -> None:
        _integer(self, 1, "timesteps", "n_envs", "nearest", "max_steps", "n_steps", "batch_size", "n_epochs",
                 "eval_every", "eval_episodes", "checkpoint_every")
        _integer(self, 0, "seed")
        _positive(self, "lr", "gamma", "gae_lambda")
        if self.ent_coef < 0:
            raise ConfigError("ent_coef", self.ent_coef, "a number >= 0")



@dataclass(frozen=True)
class MPCConfig:
    horizon_steps: int = 20
    dt: float = 0.05
    max_obstacles: int = 8
    """The nearest this many events enter the OCP."""
    margin: float = 0.3
    """Extra clearance (m) on top of the two radii."""
    w_pos: float = 1.0
    w_vel: float = 2.0
    w_acc: float = 0.02
    slack_l1: float = 100.0
    slack_l2: float = 1000.0
    v_max: float = 5.0
    a_max: float = 10.0
    ego_radius: float = 0.25
    intruder_radius: tuple[float, float, float] = (0.30, 0.15, 0.30)

    @classmethod
    def from_world(cls, world: WorldConfig) -> "MPCConfig":
        return cls(dt=world.dt, v_max=world.v_max, a_max=world.a_max, ego_radius=world.ego_radius,
                   intruder_radius=world.intruder_radius)



@dataclass(frozen=True)
class ReproduceConfig:
    """``era reproduce``: every stage's budget. The profiles below fill it in; ``full`` is the
    paper's protocol (§III), ``quick`` a ≤ 20-minute run, ``tiny`` what the test suite runs."""

    profile: str = "full"
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    """The main refinement run; it checkpoints every ``save_every`` episodes (paper: Ep. 0 … 700)."""
    ablation_episodes: int = 100
    """The checkpoint the ablations, the data-fraction runs and the figures use (paper: Ep. 100)."""
    fractions: tuple[float, ...] = (0.25, 0.5)
    """Expert-data fractions for "ERA x %" against "BC-IL x %"."""
    bc: BCConfig = field(default_factory=BCConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    bench: BenchConfig = field(default_factory=BenchConfig)
    validation_max_steps: int = 2000
    latency_batches: tuple[int, ...] = (1, 256)
    latency_iterations: int = 200
    latency_warmup: int = 30
    latency_precisions: tuple[str, ...] = ("float32", "float16")
    scale_sizes: tuple[int, ...] = (100_000, 300_000, 1_000_000)
    scale_backends: tuple[str, ...] = ("exact", "hnsw", "ivf")

    def __post_init__(self) -> None:
        _integer(self, 1, "ablation_episodes", "validation_max_steps", "latency_iterations")
        _integer(self, 0, "latency_warmup")
        r = self.refine
        if self.ablation_episodes > r.episodes or self.ablation_episodes % r.save_every:
            raise ConfigError("ablation_episodes", self.ablation_episodes,
                              f"a checkpoint of the main run (a multiple of save_every = {r.save_every}, "
                              f"at most {r.episodes})")
        if not all(isinstance(f, float) and 0 < f < 1 for f in self.fractions):
            raise ConfigError("fractions", self.fractions, "fractions in (0, 1)")
        for b in self.latency_batches:
            if not (isinstance(b, int) and b >= 1):
                raise ConfigError("latency_batches", self.latency_batches, "positive batch sizes")
        for k in self.scale_backends:
            if k not in INDEX_KINDS:
                raise ConfigError("scale_backends", k, f"one of {', '.join(INDEX_KINDS)}")


def reproduce_profile(name: str) -> ReproduceConfig:
    """The named ``era reproduce`` profile: ``full``, ``quick`` or ``tiny``."""
    if name == "full":
        return ReproduceConfig()
    if name == "quick":  # the paper's data and pretraining; shorter refinement, fewer and shorter runs
        return ReproduceConfig(
            profile="quick", refine=RefineConfig(episodes=100, save_every=50), ablation_episodes=50,
            ppo=PPOConfig(timesteps=50_000, eval_every=25_000, checkpoint_every=25_000),
            bench=BenchConfig(episodes=5), scale_sizes=(100_000,))
    if name == "tiny":
        return ReproduceConfig(
            profile="tiny", dataset=DatasetConfig(episodes=4, seed=2),
            pretrain=PretrainConfig(epochs=2, hidden=32, latent_dim=16, batch_size=128),
            refine=RefineConfig(episodes=2, save_every=1, max_steps=60), ablation_episodes=1,
            bc=BCConfig(epochs=2, hidden=(32,)),
            ppo=PPOConfig(timesteps=256, n_envs=2, n_steps=128, batch_size=64, n_epochs=1, hidden=(16,),
                          eval_every=256, eval_episodes=1, checkpoint_every=256, max_steps=60),
            bench=BenchConfig(episodes=1, max_steps=60), validation_max_steps=60,
            latency_batches=(1, 4), latency_iterations=5, latency_warmup=1, latency_precisions=("float32",),
            scale_sizes=(3000,), scale_backends=("exact", "hnsw"))
    raise ConfigError("profile", name, "one of full, quick, tiny")


REPRODUCE_PROFILES = ("quick", "full", "tiny")


def to_dict(cfg: Any) -> dict[str, Any]:
    """A config as plain JSON-ready data (tuples become lists)."""
    return asdict(cfg)


def from_dict(cls: type, data: dict[str, Any]) -> Any:
    """Rebuild a (nested) config written by :func:`to_dict`; unknown keys are refused."""
    if not isinstance(data, dict):
        raise ConfigError(cls.__name__, data, "a mapping of fields")
    known = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in known:
            raise ConfigError(f"{cls.__name__}.{key}", value, f"one of the fields {', '.join(known)}")
        default = getattr(cls(), key) if _has_all_defaults(cls) else None
        if hasattr(default, "__dataclass_fields__"):
            kwargs[key] = from_dict(type(default), value)
        elif isinstance(value, list):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    return cls(**kwargs)


def _has_all_defaults(cls: type) -> bool:
    try:
        cls()
    except TypeError:
        return False
    return True


__all__ = [
    "BCConfig", "DEFAULT_PPO_TIMESTEPS", "MPCConfig", "PPOConfig", "ERAConfig", "INDEX_KINDS", "IndexConfig",
    "PretrainConfig", "RefineConfig", "BIRD", "COLLISION", "DRONE", "ENCOUNTER_MODES", "EVENT_DIM", "INTRUDER_CAP",
    "INTRUDER_TYPES",
    "PROFILES", "SAFE", "STATIC", "WARNING", "BenchConfig", "CurriculumConfig", "DatasetConfig",
    "EventConfig", "ExpertSpawnerConfig", "GoalSamplingConfig", "NominalConfig", "RewardConfig",
    "VPFConfig", "WorldConfig", "from_dict", "replace", "to_dict",
]
