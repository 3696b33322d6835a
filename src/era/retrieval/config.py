"""ERA's decision configs: the retrieval index, the coverage fallback, the decision itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

from era.config import require_integer, require_non_negative, require_positive, require_vector3
from era.errors import ConfigError
from era.forecast.config import SearchConfig
from era.world.config import V_MAX, EventConfig, NominalConfig, VPFConfig, WorldConfig

INDEX_KINDS = ("exact", "faiss-flat", "hnsw", "hnsw-sq8", "ivf", "ivf-pq", "sq-fp16", "auto")


@dataclass(frozen=True)
class IndexConfig:
    """Approximate retrieval indexes behind the bank's one ``search`` (FAISS)."""

    auto_threshold: int = 5000
    """``auto``: exact search below this bank size; from it on, the cheapest index (distance computations
    counted per query) whose decisions are exact search's on a probe of real event lists (exact, HNSW at
    the smallest efSearch or IVF at the smallest nprobe that matches; HNSW whenever within 50 % of the
    cheapest), chosen again each time the bank doubles and cached in the checkpoint's index file
    (:mod:`era.retrieval.index`)."""
    hnsw_m: int = 32
    """HNSW links per node."""
    hnsw_ef_construction: int = 40
    """HNSW efConstruction."""
    hnsw_ef_search: int = 64
    """HNSW efSearch."""
    ivf_nlist: int = 1024
    """IVF inverted lists (capped at size/39 for small banks)."""
    ivf_nprobe: int = 16
    """IVF lists probed."""
    ivf_train_per_list: int = 256
    """IVF k-means samples per list (FAISS's default cap; fewer trains a fleet-sized bank's lists in
    minutes instead of an hour)."""
    pq_m: int = 16
    """IVF-PQ sub-quantizers (must divide the latent dimension)."""
    pq_bits: int = 8
    """IVF-PQ bits per sub-quantizer code."""
    rerank_factor: int = 4
    """ivf-pq / hnsw-sq8: candidates re-ranked exactly, × k."""
    threads: int = 1
    """FAISS OpenMP threads (single queries are fastest on one)."""
    recall_floor: float | None = None
    """If set, an index is checked when built (recall@5 on 256 perturbed bank latents) ..."""
    fallback_to_exact: bool = False
    """... and one below the floor is refused, or, if this is true, replaced by exact search."""
    compact_tombstones: float = 0.25
    """Replacing an entry adds its new latent to a FAISS index and tombstones the old one; the
    index is rebuilt once tombstones exceed this fraction of the live entries (replacement
    amortised O(1); 0 rebuilds on every replacement)."""

    def __post_init__(self) -> None:
        if self.recall_floor is not None and not (0.0 <= self.recall_floor <= 1.0):
            raise ConfigError("recall_floor", self.recall_floor, "a recall in [0, 1]")
        require_non_negative(self, "compact_tombstones")
        require_integer(self, 1, "auto_threshold", "hnsw_m", "hnsw_ef_construction", "hnsw_ef_search", "ivf_nlist",
                 "ivf_nprobe", "ivf_train_per_list", "pq_m", "pq_bits", "rerank_factor", "threads")


@dataclass(frozen=True)
class CoverageFallbackConfig:
    """The coverage fallback of an ERA decision (``era.retrieval.confidence``): the on-board teacher, or a brake."""

    teacher: VPFConfig = field(default_factory=VPFConfig)
    """The VPF teacher flown on the same observation (its command clipped to ERA's ``v_max``)."""
    horizon: float = 0.5
    """The teacher's command is *unsafe* when, held for this long (s) ..."""
    samples: int = 10
    """... and checked at this many evenly spaced instants of it ..."""
    a_max: float = WorldConfig().a_max
    """... with the ego tracking it under this acceleration limit (m/s^2; the world's) and every intruder
    keeping its observed velocity, a predicted surface distance is below 0; then the fallback brakes
    (commands zero velocity) if braking is predicted to keep a larger clearance."""
    ego_radius: float = WorldConfig().ego_radius
    """Ego radius (m; the world's) ..."""
    intruder_radius: tuple[float, float, float] = WorldConfig().intruder_radius
    """... and intruder radii by type code, drone / bird / static (m; the world's)."""

    def __post_init__(self) -> None:
        require_positive(self, "horizon", "a_max", "ego_radius")
        require_integer(self, 1, "samples")
        require_vector3(self, "intruder_radius")
        if min(self.intruder_radius) <= 0:
            raise ConfigError("intruder_radius", self.intruder_radius, "three radii > 0")
        if not isinstance(self.teacher, VPFConfig):
            raise ConfigError("teacher", self.teacher, "a VPFConfig")


#: When verification's wide search runs (``VerifyConfig.search_trigger``).
SEARCH_TRIGGERS = ("contact", "warning")
#: ``VerifyConfig.search_candidates`` choices.
SEARCH_CANDIDATES = ("full", "seeded")


@dataclass(frozen=True)
class VerifyConfig:
    """Verified retrieval: every decision's candidates checked against the event list's forecast
    (:mod:`era.retrieval.verify`) before one flies."""

    #: A checkpoint written before ``search_trigger`` existed flew the search on contact only.
    ABSENT_FIELDS: ClassVar[dict[str, Any]] = {"search_trigger": "contact"}

    slack: float = 1.0
    """The fused action flies while its predicted safety cost (the collision and warning terms) is within
    this of the safest candidate's, and it is predicted contact-free whenever some candidate is ..."""
    search: bool = True
    """... when every retrieved candidate is predicted to collide, the planner's wide search decides
    (false: the safer of the nominal and a brake)."""
    search_trigger: str = "warning"
    """When the wide search runs: ``contact``, when every retrieved candidate is predicted to collide;
    ``warning``, also when none is predicted to keep out of warning range (its command then flies only
    where its safety cost is lower than the chosen candidate's by more than ``slack``). ``warning`` is
    the default since it measured safer and more successful on the world model's forecast (docs/results.md,
    "The world model"); checkpoints written before keep the ``contact`` they flew (:attr:`ABSENT_FIELDS`)."""
    planner: SearchConfig = field(default_factory=SearchConfig)
    """The forecast's horizon and cost weights, and the wide search's candidates (the planner's search)."""
    search_candidates: str = "full"
    """The wide search's candidates: ``full``, the planner's (249 by default); ``seeded``, a quarter as many
    (:func:`era.forecast.search.seeded_candidates`: a coarse ring, and perturbations of the ``seeds``
    retrieved candidates of least predicted safety cost)."""
    seeds: int = 3
    """``seeded``: the retrieved candidates (entries and clusters) the search perturbs."""

    def __post_init__(self) -> None:
        require_non_negative(self, "slack")
        require_integer(self, 1, "seeds")
        if self.search_candidates not in SEARCH_CANDIDATES:
            raise ConfigError("search_candidates", self.search_candidates,
                              " or ".join(map(repr, SEARCH_CANDIDATES)))
        if not isinstance(self.search, bool):
            raise ConfigError("search", self.search, "true or false")
        if self.search_trigger not in SEARCH_TRIGGERS:
            raise ConfigError("search_trigger", self.search_trigger, " or ".join(map(repr, SEARCH_TRIGGERS)))
        if type(self.planner) is not SearchConfig:  # an OracleConfig's sensing radius would mean nothing here
            raise ConfigError("planner", self.planner, "a SearchConfig")


#: The paper's ERA (§II): reliability acts only inside the softmax (no gate), there is no coverage
#: fallback and no verification; the retrieved action always flies. ``era reproduce`` and the
#: ablation's rows fly it.
PAPER_ERA: dict[str, Any] = {"reliability_floor": 0.0, "confidence_fallback": False, "verify": False}


@dataclass(frozen=True)
class ERAConfig:
    """The deployed ERA pipeline: retrieve, gate, filter, fuse, and the coverage fallback."""

    #: Files written before a field's rename carry its old name (:func:`era.config.from_dict` reads both).
    RENAMED_FIELDS: ClassVar[dict[str, str]] = {"fallback": "coverage_fallback"}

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
    """Retrieval: ``exact`` (NumPy), ``faiss-flat``, ``hnsw``, ``ivf``, ``hnsw-sq8`` and ``ivf-pq`` (8-bit /
    PQ codes, exact re-ranking), ``sq-fp16`` (float16 codes), or ``auto`` (exact below ``index.auto_threshold``, else the
    cheapest index whose decisions are exact search's: :func:`era.retrieval.index.choose_index`)."""
    index: IndexConfig = field(default_factory=IndexConfig)
    nominal: NominalConfig = field(default_factory=NominalConfig)
    v_max: float = V_MAX
    reliability_floor: float = 0.05
    """Candidates whose reliability ρ is below this are gated out before the softmax; a decision with
    none left flies the coverage fallback (0: no gate)."""
    confidence_fallback: bool = True
    """A decision whose confidence (``era.retrieval.confidence``) is below the checkpoint's calibrated threshold
    flies the coverage fallback (``coverage_fallback``) instead of the retrieved action."""
    confidence_quantile: float = 0.05
    """The calibrated threshold: this quantile of the confidence of held-out bank scenes (each sampled
    entry's own scene, retrieved against the entries of other episodes) ..."""
    confidence_samples: int = 2000
    """... on this many sampled entries (also the sample of nearest-neighbour distances stored)."""
    coverage_fallback: CoverageFallbackConfig = field(default_factory=CoverageFallbackConfig)
    """What the coverage fallback flies."""
    verify: bool = True
    """Check every candidate against the event list's forecast after fusion (``verification``); false
    flies the fused action unchecked, as the paper's ERA does."""
    verification: VerifyConfig = field(default_factory=VerifyConfig)
    """How the check decides."""

    @classmethod
    def paper(cls, **overrides: Any) -> ERAConfig:
        """The paper's ERA (:data:`PAPER_ERA`): our extensions, the reliability gate and the coverage
        fallback, off; ``overrides`` on top."""
        return cls(**{**PAPER_ERA, **overrides})

    def __post_init__(self) -> None:
        require_integer(self, 1, "k", "confidence_samples")
        require_positive(self, "tau", "v_max")
        for name in ("reliability_floor", "confidence_quantile"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0.0 <= v < 1.0):
                raise ConfigError(name, v, "a number in [0, 1)")
        if not isinstance(self.verify, bool):
            raise ConfigError("verify", self.verify, "true or false")
        if not isinstance(self.confidence_fallback, bool):
            raise ConfigError("confidence_fallback", self.confidence_fallback, "true or false")
        if not (-1.0 <= self.cws_threshold <= 1.0):
            raise ConfigError("cws_threshold", self.cws_threshold, "a cosine in [-1, 1]")
        if self.backend not in INDEX_KINDS:
            raise ConfigError("backend", self.backend, f"one of {', '.join(INDEX_KINDS)}")


@dataclass(frozen=True)
class PretrainConfig:
    """Encoder pretraining ``λ_m L_metric + λ_i L_imitation`` and the offline bank."""

    epochs: int = 30
    """Training epochs."""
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
    """Training seed."""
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
    bank_every: int = 1
    """At most this many consecutive engaged steps of an episode become one bank entry, which keeps their
    span as its provenance (the encoder and the dynamics still learn from every pair; 1: every pair its
    own entry). The entry holds its first step's latent, action and scene (:mod:`era.retrieval.condense`)."""
    bank_merge_latent: float | None = None
    """A run of ``bank_every`` only grows while its latents stay within this squared distance of its
    first (None: no such limit)."""
    era: ERAConfig = field(default_factory=ERAConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    events: EventConfig = field(default_factory=EventConfig)

    def __post_init__(self) -> None:
        require_integer(self, 1, "epochs", "batch_size", "hidden", "latent_dim", "threads", "dphys_nearest", "bank_every")
        require_integer(self, 0, "seed")
        require_positive(self, "lr", "dphys_radius", "dphys_speed_scale", "ridge")
        require_non_negative(self, "weight_decay", "lambda_metric", "lambda_imitation", "dphys_context_weight")
        if not (0.0 < self.holdout < 1.0):
            raise ConfigError("holdout", self.holdout, "a fraction in (0, 1)")
        if self.bank_merge_latent is not None and not (math.isfinite(self.bank_merge_latent) and self.bank_merge_latent >= 0):
            raise ConfigError("bank_merge_latent", self.bank_merge_latent, "a squared latent distance >= 0, or None")
