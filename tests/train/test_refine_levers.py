"""The improved refinement's levers: the paper's mode stays bit for bit, each lever does what it says."""

import hashlib
import json
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from era.artifacts.translog import TransitionLog
from era.codes import COLLISION, SAFE, WARNING
from era.controllers.era import coverage_teacher
from era.errors import ConfigError
from era.retrieval import checkpoint
from era.retrieval.bank import (
    SOURCE_EXPERT,
    SOURCE_NAMES,
    SOURCE_ONLINE,
    SOURCE_ONLINE_ORACLE,
    SOURCE_ONLINE_SELF,
    SOURCE_ONLINE_TEACHER,
)
from era.retrieval.decide import decide, used_entries
from era.train.refine.config import RefineConfig, refine_mode
from era.train.refine.learner import EpisodeLearner as _EpisodeLearner
from era.train.refine.run import refine
from era.world.events import from_lists
from era.world.rewards import step_reward
from era.world.sim import StepOutcome

REFERENCE = Path(__file__).parent / "data" / "refine_paper"
PAPER_RUNS = {  # the small runs the reference holds (capacity: the replacement path, and blame)
    "plain": dict(episodes=3, save_every=3, max_steps=150),
    "capacity": dict(episodes=2, save_every=2, max_steps=150, capacity=817, blame_steps=2),
}


class PaperLearner:
    """The refinement's per-step learner exactly as it was before the improved refinement's levers (copied verbatim
    from ``era.train.refine.run``, only the source code spelled out): the definition of "the paper's mode"."""

    def __init__(self, ckpt, cfg, controller, episode, goal_distance):
        self.ckpt, self.cfg, self.ctrl, self.episode = ckpt, cfg, controller, episode
        self.prev_goal = goal_distance
        dim = ckpt.encoder.latent_dim
        self.obs: list = []
        self.z: list[np.ndarray] = []
        self.a: list[np.ndarray] = []
        self.engaged_dec: list[bool] = []
        self.used: list[np.ndarray] = []
        self.outcome: list[int] = []
        self.reward: list[float] = []
        self.engaged: list[bool] = []
        self.zero = np.zeros(dim, np.float32)
        self.appended = self.merged = self.replaced = self.downweighted = 0

    def __call__(self, t, obs, cmd, out):
        cfg, bank = self.cfg, self.ckpt.bank
        dec = self.ctrl.last_decision
        on = len(dec.rows) == 1
        self.obs.append(obs)
        self.z.append(dec.z[0] if on else self.zero)
        self.a.append(dec.residual[0].astype(np.float32))
        self.engaged_dec.append(on)
        self.used.append(used_entries(dec, 0) if on else np.zeros(0, np.int64))
        o = int(out.outcome[0])
        self.outcome.append(o)
        engaged = bool(obs.intruder_mask.any()) or o != SAFE  # as the benchmark counts (the ground alone: no)
        self.engaged.append(engaged)
        gd = float(out.goal_distance[0])
        r = step_reward(out.outcome, out.min_surface_distance, np.array([self.prev_goal - gd]), np.array([engaged]),
                        out.newly_reached, cfg.reward)
        self.prev_goal = gd
        self.reward.append(float(r[0]))
        # reliability: the entries that shaped this (and optionally the previous) decisions
        if o in (WARNING, COLLISION):
            factor = cfg.warning_factor if o == WARNING else cfg.collision_factor
            blamed = np.concatenate(self.used[max(0, t - cfg.blame_steps): t + 1])
            if blamed.size:
                bank.downweight(blamed, factor, cfg.rho_min)
                self.downweighted += int(blamed.size)
        # growth: decision c = t − H + 1 is settled once its H outcomes are in
        c = t - cfg.growth_horizon + 1
        if c >= 0 and self.engaged_dec[c] and all(x == SAFE for x in self.outcome[c: t + 1]):
            self._grow(c)

    def _grow(self, c):
        cfg, bank = self.cfg, self.ckpt.bank
        z, a, z_next = self.z[c], self.a[c], self.z[c + 1]
        d, i = bank.search(z[None], 1)
        if d[0, 0] < cfg.merge_distance2 and np.linalg.norm(bank.action[i[0, 0]] - a) < cfg.merge_action:
            self.merged += 1
            return
        if cfg.capacity is not None and len(bank) >= cfg.capacity:
            # "nearest": the new experience supersedes the entry it makes most redundant
            j = int(i[0, 0]) if cfg.replacement == "nearest" else bank.eviction_candidate(cfg.replacement)
            bank.replace(j, z, a, z_next, SOURCE_ONLINE, self.episode, c)
            self.replaced += 1
            return
        bank.add(z[None], a[None], z_next[None], SOURCE_ONLINE, self.episode, c)
        self.appended += 1


def _digest(run: Path, name: str) -> dict[str, str]:
    """The hashes the reference holds: every bank array, Ψ, Γ and the log (timings left out)."""
    c = checkpoint.load(run / name)
    h = {f"bank.{f}": hashlib.sha256(np.ascontiguousarray(getattr(c.bank, f)).tobytes()).hexdigest()
         for f in ("z", "action", "reliability", "z_next", "source", "episode", "step")}
    h["psi"] = hashlib.sha256(c.dynamics.psi.tobytes()).hexdigest()
    h["gamma"] = hashlib.sha256(c.dynamics.gamma.tobytes()).hexdigest()
    db = sqlite3.connect(run / "transitions.sqlite")
    tr = db.execute("SELECT * FROM transitions ORDER BY episode, step").fetchall()
    cols = [r[1] for r in db.execute("PRAGMA table_info(episodes)").fetchall()]
    keep = [c for c in cols if c not in ("wall_s", "content_sha256")]
    ep = db.execute(f"SELECT {','.join(keep)} FROM episodes ORDER BY episode").fetchall()
    extras = db.execute("SELECT COUNT(*) FROM episode_extras").fetchone()[0]
    db.close()
    assert extras == 0  # the paper's mode logs exactly what it always did
    h["log.transitions"] = hashlib.sha256(repr(tr).encode()).hexdigest()
    h["log.episodes"] = hashlib.sha256(repr(ep).encode()).hexdigest()
    return h


def _paper_run(out: Path, label: str, learner=None) -> tuple[list[dict], dict[str, str]]:
    """One reference run from the stored source (with ``learner`` in place of the refinement's own)."""
    import era.train.refine.run as refine_module

    kw = PAPER_RUNS[label]
    source = out / "source"
    if not source.exists():
        shutil.copytree(REFERENCE / "source", source)
    own = refine_module._EpisodeLearner
    refine_module._EpisodeLearner = learner or own
    try:
        episodes = refine(source, RefineConfig.paper(**kw), out / label, progress=False)
    finally:
        refine_module._EpisodeLearner = own
    summary = [{k: e[k] for k in ("episode", "steps", "appended", "merged", "replaced", "bank_size", "downweighted")}
               for e in episodes]
    return summary, _digest(out / label, f"ep{kw['episodes']:03d}")


@pytest.mark.every_dispatch
@pytest.mark.parametrize("label", list(PAPER_RUNS))
def test_paper_mode_is_the_refinement_before_the_levers_bit_for_bit(tmp_path, label):
    """``--mode paper`` gives exactly the bank arrays, Ψ and log of the learner as it was before the
    improved refinement's levers (:class:`PaperLearner`), run on the same loop."""
    assert RefineConfig.paper(**PAPER_RUNS[label]).mode == "paper"
    assert _paper_run(tmp_path / "new", label) == _paper_run(tmp_path / "old", label, PaperLearner)


#: The reference's arrays that hold integers (sources, episodes, steps): the same on every machine.
INTEGER_ARRAYS = ("bank.source", "bank.episode", "bank.step")


def _reference() -> dict:
    ref = json.loads((REFERENCE / "reference.json").read_text())
    assert ref.get("format") == "era-refine-reference" and ref.get("version") == 2, "reference.json: another format"
    return ref


@pytest.mark.every_dispatch
@pytest.mark.parametrize("label", list(PAPER_RUNS))
def test_paper_mode_keeps_the_stored_integer_summaries(tmp_path, label):
    """``tests/train/data/refine_paper``: what a run of the paper's mode from the stored source checkpoint
    cannot move on any machine: each episode's steps, appended, merged, replaced and downweighted
    entries, and the bank's integer arrays."""
    ref = _reference()["integers"][label]
    episodes, hashes = _paper_run(tmp_path, label)
    assert episodes == ref["episodes"]  # the first episode that differs, if any
    assert {k: hashes[k] for k in INTEGER_ARRAYS} == ref["hashes"]


@pytest.mark.every_dispatch
@pytest.mark.parametrize("label", list(PAPER_RUNS))
def test_paper_mode_matches_the_float_hashes_stored_for_this_dispatch(tmp_path, label):
    """The bank's latents, actions and reliabilities, Ψ, Γ and the log, bit for bit as the refinement
    before the levers wrote them on a machine that dispatches as this one (:func:`era.machine.fingerprint`:
    NumPy's SIMD targets and the BLAS kernels decide the last bits). ``python tests/train/test_refine_levers.py``
    adds this machine's capture (made with :class:`PaperLearner`)."""
    from era import machine

    captures = {c["fingerprint"]: c for c in _reference()["captures"]}
    here = machine.fingerprint()
    if here not in captures:
        pytest.skip(f"no float hashes captured on this dispatch ({machine.describe()}); "
                    f"captured on: {'; '.join(c['machine'] for c in captures.values())}")
    episodes, hashes = _paper_run(tmp_path, label)
    assert hashes == captures[here]["hashes"][label]


def test_modes_and_bad_lever_settings():
    assert RefineConfig().mode == "paper" and RefineConfig.improved().mode == "improved"
    assert RefineConfig(label="teacher").mode == "custom"
    imp = RefineConfig.improved()
    assert imp.label == "hindsight" and imp.oracle.sensing_radius == 5.0 and imp.min_growth_speed > 0
    for field, value in [("label", "oracle"), ("relabel", "some"), ("min_growth_speed", -1.0),
                         ("min_growth_progress", float("nan")), ("stall_steps", -2), ("stall_factor", 0.0),
                         ("reliability_gate", 1.5), ("teacher", "vpf")]:
        with pytest.raises(ConfigError, match=field):
            RefineConfig(**{field: value})
    with pytest.raises(ConfigError, match="mode"):
        refine_mode("best")
    assert SOURCE_NAMES[SOURCE_ONLINE_SELF] == "online-self" and SOURCE_NAMES[SOURCE_ONLINE_TEACHER] == "online-teacher"
    assert SOURCE_NAMES[SOURCE_ONLINE_ORACLE] == "online-oracle" and SOURCE_NAMES[SOURCE_EXPERT] == "expert"


# -- the learner, step by step -------------------------------------------------------------------


def _outcome(kind, goal=10.0, surface=2.0):
    return StepOutcome(np.array([surface]), np.array([surface + 0.5]), np.array([kind], np.int8),
                       np.array([False]), np.array([False]), np.array([goal]))


class _Fake:
    def __init__(self, ckpt, obs):
        self.last_decision = decide(ckpt, ckpt.era, obs, teacher=coverage_teacher(ckpt.era))


def _obs(shift=0.0, goal=20.0):
    ev = np.array([[0, 2.0 + shift, 0.5, 0, -3.0, 0, 0, 3.0, 0, 0, goal, 0, 0]])
    return from_lists([ev], np.array([[3.0, 0, 0]]), np.array([[goal, 0, 0]]))


def _drive(ckpt, cfg, kinds, goals=None):
    """Feed the learner engaged steps of outcomes ``kinds``; ``goals``: the goal distance after each
    step (default: 0.2 m closer every step, from 10 m)."""
    obs = [_obs(0.3 * i) for i in range(len(kinds))]
    goals = goals or [10.0 - 0.2 * (t + 1) for t in range(len(kinds))]
    learner = _EpisodeLearner(ckpt, cfg, _Fake(ckpt, obs[0]), 4, 10.0)
    for t, (o, k) in enumerate(zip(obs, kinds)):
        learner.ctrl = _Fake(ckpt, o)
        learner(t, o, learner.ctrl.last_decision.command, _outcome(k, goal=goals[t]))
    return learner, obs


def test_teacher_label_grows_the_vpf_residual_for_unsafe_windows(tiny_checkpoint):
    from era.controllers.vpf import VPFController
    from era.world.actions import nominal_velocity

    ckpt = checkpoint.load(tiny_checkpoint[0])
    n0 = len(ckpt.bank)
    cfg = RefineConfig(growth_horizon=3, label="teacher", merge_distance2=0.0)
    kinds = [SAFE, SAFE, SAFE, WARNING, SAFE, SAFE, SAFE, SAFE]
    learner, obs = _drive(ckpt, cfg, kinds)
    # settled decisions 0..5: 0, 4, 5 safe (own action); 1, 2, 3 saw the warning (teacher label)
    new = np.arange(n0, len(ckpt.bank))
    assert ckpt.bank.source[new].tolist() == [SOURCE_ONLINE_SELF, SOURCE_ONLINE_TEACHER, SOURCE_ONLINE_TEACHER,
                                              SOURCE_ONLINE_TEACHER, SOURCE_ONLINE_SELF, SOURCE_ONLINE_SELF]
    assert ckpt.bank.step[new].tolist() == [0, 1, 2, 3, 4, 5]
    for row, c in zip(new[1:4], (1, 2, 3)):
        want = VPFController(cfg.teacher).act(obs[c]) - nominal_velocity(obs[c].goal_delta, ckpt.era.nominal)
        np.testing.assert_allclose(ckpt.bank.action[row], want[0], rtol=1e-5, atol=1e-6)
    assert learner.counts["relabelled"] == 3 and learner.counts["grown_teacher"] == 3
    assert ckpt.bank.provenance(int(new[1])).source == "online-teacher"


def test_relabel_all_labels_every_settled_engaged_decision(tiny_checkpoint):
    ckpt = checkpoint.load(tiny_checkpoint[0])
    n0 = len(ckpt.bank)
    cfg = RefineConfig(growth_horizon=3, label="teacher", relabel="all", merge_distance2=0.0)
    _drive(ckpt, cfg, [SAFE] * 6)
    assert (ckpt.bank.source[n0:] == SOURCE_ONLINE_TEACHER).all() and len(ckpt.bank) - n0 == 4


def test_progress_aware_growth_skips_hover_and_no_progress_entries(tiny_checkpoint):
    ckpt = checkpoint.load(tiny_checkpoint[0])
    n0 = len(ckpt.bank)
    # the goal distance never changes: no window makes progress
    cfg = RefineConfig(growth_horizon=3, min_growth_progress=0.05, merge_distance2=0.0)
    learner, _ = _drive(ckpt, cfg, [SAFE] * 6, goals=[10.0] * 6)
    assert len(ckpt.bank) == n0 and learner.counts["skipped_no_progress"] == 4
    # commands slower than the threshold are never appended
    cfg = RefineConfig(growth_horizon=3, min_growth_speed=6.0, merge_distance2=0.0)  # above v_max: every one
    learner, _ = _drive(ckpt, cfg, [SAFE] * 6)
    assert len(ckpt.bank) == n0 and learner.counts["skipped_slow"] == 4


def test_stalls_cost_the_entries_that_shaped_them(tiny_checkpoint):
    ckpt = checkpoint.load(tiny_checkpoint[0])
    cfg = RefineConfig(growth_horizon=3, stall_steps=3, stall_progress=0.5, stall_factor=0.5, merge_distance2=0.0)
    before = ckpt.bank.reliability.copy()
    learner, _ = _drive(ckpt, cfg, [SAFE] * 6, goals=[10.0] * 6)
    assert learner.counts["stalled"] == 4  # steps 2..5 end three steps without progress
    assert (ckpt.bank.reliability[: len(before)] < before).any()
    ckpt2 = checkpoint.load(tiny_checkpoint[0])
    learner, _ = _drive(ckpt2, cfg, [SAFE] * 6)  # 0.2 m per step: 0.6 m per three steps, no stall
    assert learner.counts["stalled"] == 0


# -- whole runs ------------------------------------------------------------------------------------


def test_hindsight_run_grows_oracle_entries_and_logs_its_counters(tiny_checkpoint, tmp_path):
    cfg = RefineConfig(episodes=2, save_every=1, max_steps=120, label="hindsight", difficulty_base=0.9)
    episodes = refine(tiny_checkpoint[0], cfg, tmp_path / "run", progress=False)
    assert all("grown_oracle" in e and "relabel_s" in e for e in episodes)
    c = checkpoint.load(tmp_path / "run" / "ep002")
    oracle = int((c.bank.source == SOURCE_ONLINE_ORACLE).sum())
    assert oracle == sum(e["grown_oracle"] for e in episodes) > 0
    assert sum(e["relabelled"] for e in episodes) >= oracle
    # the encoder stays frozen and Γ fixed
    src = checkpoint.load(tiny_checkpoint[0])
    np.testing.assert_array_equal(c.dynamics.gamma, src.dynamics.gamma)
    for a, b in zip(c.encoder.__dict__.values(), src.encoder.__dict__.values()):
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
    with TransitionLog(tmp_path / "run" / "transitions.sqlite") as log:
        assert log.verify() == 2  # the extras are covered by each episode's hash
    header = (tmp_path / "run" / "training.csv").read_text().splitlines()[0]
    assert "grown_oracle" in header and "relabel_s" not in header  # a timing: in the log, as wall_s
    # re-running the same run resumes (the identity holds the levers)
    assert len(refine(tiny_checkpoint[0], cfg, tmp_path / "run", progress=False)) == 2


def test_a_run_directory_from_before_the_levers_resumes_in_paper_mode(tiny_checkpoint, tmp_path):
    from era.artifacts.io import read_json, write_json
    from era.train.refine.run import RUN_FORMAT, RUN_VERSION

    run = tmp_path / "run"
    cfg = RefineConfig(episodes=2, save_every=1, max_steps=40)
    refine(tiny_checkpoint[0], cfg, run, progress=False)
    old = read_json(run / "run.json", RUN_FORMAT, RUN_VERSION, "run")
    old.pop("sha256")
    for f in ("label", "relabel", "teacher", "oracle", "min_growth_speed", "min_growth_progress", "stall_steps",
              "stall_progress", "stall_factor", "reliability_gate"):
        old["config"].pop(f)
    write_json(run / "run.json", old)
    assert len(refine(tiny_checkpoint[0], cfg, run, progress=False)) == 2
    from era.errors import InputError

    with pytest.raises(InputError, match="another configuration"):
        refine(tiny_checkpoint[0], RefineConfig(episodes=2, save_every=1, max_steps=40, label="teacher"), run,
               progress=False)


if __name__ == "__main__":  # add (or renew) this dispatch's capture; the integer part must agree with every machine's
    import tempfile

    from era import machine
    from era.artifacts.io import write_text

    path = REFERENCE / "reference.json"
    ref = json.loads(path.read_text()) if path.exists() else {}
    if ref.get("version") != 2:
        ref = {"format": "era-refine-reference", "version": 2, "integers": {}, "captures": []}
    with tempfile.TemporaryDirectory() as tmp:
        runs = {name: _paper_run(Path(tmp), name, PaperLearner) for name in PAPER_RUNS}
    integers = {name: {"config": PAPER_RUNS[name], "episodes": episodes, "hashes": {k: hashes[k] for k in INTEGER_ARRAYS}}
                for name, (episodes, hashes) in runs.items()}
    if ref["integers"] and ref["integers"] != integers:
        raise SystemExit("the integer summaries differ from the stored ones: a change moved every machine's run; "
                         f"remove {path} to start the reference afresh")
    ref["integers"] = integers
    here = machine.fingerprint()
    ref["captures"] = [c for c in ref["captures"] if c["fingerprint"] != here] + [
        {"fingerprint": here, "machine": machine.describe(), "dispatch": machine.dispatch(),
         "hashes": {name: hashes for name, (_, hashes) in runs.items()}}]
    write_text(path, json.dumps(ref, indent=1) + "\n")
    print(f"wrote {path}: {len(ref['captures'])} capture(s), this one {machine.describe()}")


# -- the goal-side deadlock of the paper's refinement (README, "Why refined ERA never reaches the goal") --

HOVER = 2.07  # where the refined checkpoints of the paper's mode settled, beside a goal of radius 2.0 (m)


def _hover_world():
    """Start 12 m from the goal, a static intruder 4.5 m to the side of the goal's approach: every
    step near the goal is engaged (the intruder is inside the 5 m trigger) and safe."""
    from era.codes import STATIC
    from era.world.config import WorldConfig
    from era.world.sim import FixedIntruders, World

    fixed = FixedIntruders(np.array([[10.0, 4.5, 6.0]]), np.zeros((1, 3)), np.array([STATIC]), np.zeros(1),
                           np.zeros(1))
    return World(WorldConfig(), 1), dict(start=np.array([0.0, 0.0, 6.0]), goal=np.array([12.0, 0.0, 6.0]),
                                         fixed=fixed)


def _hover_checkpoint(tiny_checkpoint, floor):
    """Today's deadlock rebuilt: a bank whose entries all cancel the nominal velocity at 2.07 m from
    the goal (residual −2.07 m/s along the goal direction: inside the 3 m slowdown radius the nominal
    speed is the distance itself), so whatever is retrieved, ERA settles at 2.07 m and hovers."""
    from dataclasses import replace

    from era.retrieval.bank import KnowledgeBank
    from era.retrieval.encoder import encode

    ckpt = checkpoint.load(tiny_checkpoint[0])
    xs = np.linspace(6.0, 10.5, 20)
    ev = [np.array([[2, 10.0 - x, 4.5, 0.0, -1.0, 0, 0, 1.0, 0, 0, 12.0 - x, 0, 0]]) for x in xs]
    obs = from_lists(ev, np.tile([1.0, 0, 0], (len(xs), 1)), np.stack([12.0 - xs, 0 * xs, 0 * xs], axis=1))
    z = encode(ckpt.encoder, obs)
    bank = KnowledgeBank(z.shape[1])
    bank.add(z, np.tile([-HOVER, 0.0, 0.0], (len(xs), 1)), z, SOURCE_EXPERT, 0, np.arange(len(xs)))
    ckpt.bank = bank
    ckpt.era = replace(ckpt.era, reliability_floor=floor, confidence_fallback=False, backend="exact")
    return ckpt


def _fly(ckpt, cfg, steps=700):
    from era.controllers.era import ERAController
    from era.train.refine.learner import TruthTap as _TruthTap
    from era.world.rollout import run_episode

    world, where = _hover_world()
    ctrl = ERAController(ckpt)
    learner = _EpisodeLearner(ckpt, cfg, ctrl, 0, 12.0)
    actor = _TruthTap(ctrl, learner.truths) if cfg.label == "hindsight" else ctrl
    rec = run_episode(world, actor, 3, steps, goal=where["goal"], start=where["start"], fixed=where["fixed"],
                      on_step=learner)
    return rec, learner


def test_paper_mode_rebuilds_the_goal_side_deadlock_and_grows_hover_entries(tiny_checkpoint):
    ckpt = _hover_checkpoint(tiny_checkpoint, floor=0.0)
    rec, learner = _fly(ckpt, RefineConfig.paper())
    assert not rec.reached and abs(rec.final_distance - HOVER) < 0.02  # settled 2.07 m from the goal
    # the paper's growth takes the hover for a good experience at every settled step: the first
    # hover entries are appended, the same scene again merges into them (a moving scene appends anew)
    grown = ckpt.bank.source == SOURCE_ONLINE_SELF
    speeds = np.array(learner.speed)[ckpt.bank.step[grown]]
    assert grown.any() and (speeds < 0.1).any()
    assert learner.merged + learner.appended > 400


def test_improved_mode_grows_no_hover_entries_and_reaches_the_goal(tiny_checkpoint):
    ckpt = _hover_checkpoint(tiny_checkpoint, floor=RefineConfig.improved().reliability_gate)
    cfg = RefineConfig.improved()
    rec, learner = _fly(ckpt, cfg)
    grown = np.flatnonzero(ckpt.bank.source != SOURCE_EXPERT)
    assert (np.array(learner.speed)[ckpt.bank.step[grown]] >= cfg.min_growth_speed).all()  # no hover entry
    assert learner.counts["skipped_slow"] + learner.counts["skipped_no_progress"] > 0
    assert learner.counts["stalled"] > 0 and (ckpt.bank.reliability[:20] < cfg.reliability_gate).any()
    assert rec.reached  # the stalled hover entries fell below the gate, the ones left and the fallback took it home


def test_corrections_become_entries_with_their_provenance(tiny_checkpoint, tmp_path):
    """A verifying ERA learns from every override: one entry per correction, named ``verified`` or
    ``searched``, and the rates of the check per episode in training.csv."""
    from dataclasses import replace

    ckpt = checkpoint.load(tiny_checkpoint[0])
    checkpoint.save(replace(ckpt, era=replace(ckpt.era, verify=True)), tmp_path / "verified")
    cfg = RefineConfig(episodes=2, save_every=1, max_steps=120, difficulty_base=0.9, corrections=True,
                       override_factor=0.5)
    episodes = refine(tmp_path / "verified", cfg, tmp_path / "run", progress=False)
    c = checkpoint.load(tmp_path / "run" / "ep002")
    names = [c.bank.provenance(i).source for i in range(len(c.bank))]
    grown = sum(e["grown_verified"] + e["grown_searched"] for e in episodes)
    assert grown > 0 and names.count("verified") + names.count("searched") == grown
    assert all(e["overrides"] <= e["verified"] and e["override_rate"] == e["overrides"] / e["verified"]
               for e in episodes)
    assert sum(e["overrides"] for e in episodes) >= grown  # merged corrections are not appended
    header = (tmp_path / "run" / "training.csv").read_text().splitlines()[0].split(",")
    assert {"unsafe_proposal_rate", "override_rate", "search_rate", "grown_verified"} <= set(header)
