"""A condensed bank: runs of consecutive steps become one entry whose provenance still reaches every step."""

from dataclasses import replace

import numpy as np
import pytest

from conftest import TINY_PRETRAIN, busy_observations
from era.controllers.era import coverage_teacher
from era.errors import InputError
from era.retrieval.bank import KnowledgeBank
from era.retrieval.condense import condense, runs
from era.retrieval.config import PretrainConfig
from era.retrieval.decide import decide
from era.retrieval.verify import verify
from era.train.pretrain import build_checkpoint, expert_bank
from era.world.actions import nominal_velocity


def test_a_run_grows_over_consecutive_steps_of_one_episode_until_its_span_or_its_latent_stops_it():
    episode = np.array([0, 0, 0, 0, 0, 0, 1, 1])
    step = np.array([3, 4, 5, 6, 9, 10, 0, 1])  # step 9 does not follow 6; episode 1 starts anew
    z = np.array([[0.0], [0.1], [0.2], [2.0], [0.0], [0.0], [0.0], [0.0]])
    source = np.zeros(8, np.int8)
    first, span = runs(source, episode, step, z, max_span=3)
    assert first.tolist() == [0, 3, 4, 6] and span.tolist() == [3, 1, 2, 2]
    first, span = runs(source, episode, step, z, max_span=8, max_sq_latent=0.5)  # step 6 left the neighbourhood
    assert first.tolist() == [0, 3, 4, 6] and span.tolist() == [3, 1, 2, 2]
    first, span = runs(source, episode, step, z, max_span=8, max_sq_latent=0.03)
    assert first.tolist() == [0, 2, 3, 4, 6] and span.tolist() == [2, 1, 1, 2, 2]
    with pytest.raises(InputError, match="max_span"):
        runs(source, episode, step, z, max_span=0)


def test_condensation_keeps_every_entrys_provenance_reachable(tiny_dataset, tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    full = expert_bank(tiny_dataset, ckpt.encoder, PretrainConfig(**TINY_PRETRAIN))
    small, kept = condense(full, max_span=4, max_sq_latent=float(np.median(((full.z[1:] - full.z[:-1]) ** 2).sum(1))))
    assert len(small) < len(full) and int(small.span.sum()) == len(full)
    covered = {(p.episode, s) for p in map(small.provenance, range(len(small))) for s in p.steps}
    assert covered == set(zip(full.episode.tolist(), full.step.tolist()))  # every step, exactly once
    np.testing.assert_array_equal(small.z, full.z[kept])  # each entry is a stored experience, not an average
    np.testing.assert_array_equal(small.action, full.action[kept])
    with pytest.raises(InputError, match="already condensed"):
        condense(small, 4)


def test_the_condensed_and_the_whole_bank_decide_alike_on_a_bank_entrys_own_latent(tiny_dataset):
    cfg = PretrainConfig(**TINY_PRETRAIN, bank_every=4)
    thin, report = build_checkpoint(tiny_dataset, cfg, progress=False)
    whole, _ = build_checkpoint(tiny_dataset, replace(cfg, bank_every=1), progress=False)
    assert report.report["bank_size"] == len(thin.bank) and report.report["bank_ratio"] < 0.3
    np.testing.assert_array_equal(thin.dynamics.psi, whole.dynamics.psi)  # Ψ, Γ and τ from every pair
    assert thin.tau == whole.tau and len(thin.scenes) == len(thin.bank)
    # k = 1 on a kept entry's own scene: its own action in both banks, so the same command
    one = replace(thin.era, k=1, cws=False, stability_filter=False, verify=False, confidence_fallback=False)
    engaged = np.nonzero(tiny_dataset.counts > 0)[0]
    pairs = {(e, t) for e, t in zip(thin.bank.episode.tolist(), thin.bank.step.tolist())}
    own = np.array([i for i in engaged if (tiny_dataset.episode[i], tiny_dataset.step[i]) in pairs][::5])
    obs = tiny_dataset.observations(own)
    a, b = decide(thin, one, obs, teacher=coverage_teacher(one)), decide(whole, one, obs, teacher=coverage_teacher(one))
    np.testing.assert_array_equal(thin.bank.step[a.indices[:, 0]], tiny_dataset.step[own])
    np.testing.assert_array_equal(whole.bank.step[b.indices[:, 0]], tiny_dataset.step[own])
    np.testing.assert_array_equal(a.command, b.command)


def test_a_version_2_bank_file_loads_with_one_step_per_entry(tmp_path):
    from era.artifacts.io import save_arrays
    from era.retrieval.bank import FIELDS, KIND

    bank = KnowledgeBank(2)
    bank.add(np.eye(2, dtype=np.float32), np.zeros((2, 3)), np.eye(2, dtype=np.float32), 0, 1, [5, 6])
    old = {name: getattr(bank, name) for name in FIELDS if name != "span"}
    save_arrays(tmp_path / "bank.npz", KIND, 2, old, {"dim": 2, "size": 2, "clock": 2})
    loaded = KnowledgeBank.load(tmp_path / "bank.npz")
    assert loaded.span.tolist() == [1, 1] and loaded.provenance(1).steps == range(6, 7)


def test_batched_verification_equals_the_per_row_version_exactly(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    cfg = replace(ckpt.era, verify=True)
    for obs in busy_observations(steps=5)[2:]:
        dec = decide(ckpt, cfg, obs, teacher=coverage_teacher(cfg))
        rows = dec.rows
        nominal = nominal_velocity(obs.goal_delta, cfg.nominal)
        actions = ckpt.bank.action[np.maximum(dec.indices, 0)]
        args = (dec.proposal[rows], nominal[rows], actions, dec.weights, dec.accepted, dec.cluster)
        batched = verify(obs, rows, *args, cfg.verification, cfg.v_max)
        for j, b in enumerate(rows):
            one = verify(obs, np.array([b]), *(x[j : j + 1] for x in args), cfg.verification, cfg.v_max)
            for name in ("commands", "valid", "safety", "cost", "min_clearance", "contact_time", "contact_body",
                         "flown", "command", "searched", "scored"):
                np.testing.assert_array_equal(getattr(one, name)[0], getattr(batched, name)[j], err_msg=name)
