import numpy as np
import pytest

from era.config import replace
from era.controllers.era import coverage_teacher
from era.errors import ConfigError, DataFormatError, InputError
from era.retrieval import checkpoint
from era.retrieval.bank import SOURCE_EXPERT, SOURCE_ONLINE, KnowledgeBank
from era.retrieval.config import ERAConfig, IndexConfig

EXHAUSTIVE = IndexConfig(hnsw_ef_search=400, ivf_nlist=4, ivf_nprobe=4, pq_m=4, rerank_factor=80)


def clustered(n=300, dim=16, seed=0):
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(6, dim)) * 3
    return (centres[rng.integers(0, 6, n)] + rng.normal(size=(n, dim))).astype(np.float32)


def bank_of(z, backend="exact", index=EXHAUSTIVE):
    b = KnowledgeBank(z.shape[1], backend, index)
    b.add(z, np.ones((len(z), 3)), z, SOURCE_EXPERT, 0, np.arange(len(z)))
    return b


@pytest.mark.parametrize("backend", ["faiss-flat", "hnsw", "hnsw-sq8", "ivf", "ivf-pq", "sq-fp16"])
def test_exhaustive_indexes_return_the_exact_neighbours(backend):
    z = clustered()
    q = clustered(40, seed=1)
    exact = bank_of(z).search(q, 5)
    approx = bank_of(z, backend).search(q, 5)
    np.testing.assert_array_equal(approx[1], exact[1])
    np.testing.assert_allclose(approx[0], exact[0], rtol=2e-3, atol=2e-3)
    assert bank_of(z, backend).recall(q, 5) == 1.0


def test_reindex_swaps_the_index_in_place_without_copying_the_entries():
    z = clustered(600)
    q = clustered(30, seed=4)
    bank = bank_of(z)
    latents = bank.z
    copy = bank.with_backend("hnsw-sq8")
    assert bank.reindex("hnsw-sq8") is bank and bank.backend == "hnsw-sq8"
    assert np.shares_memory(bank.z, latents) and not np.shares_memory(copy.z, latents)
    np.testing.assert_array_equal(bank.search(q, 5)[1], copy.search(q, 5)[1])
    with pytest.raises(InputError, match="backend"):
        bank.reindex("auto")


def test_recall_is_the_share_of_true_neighbours_found():
    z = clustered(2000)
    q = clustered(50, seed=3)
    weak = bank_of(z, "ivf", IndexConfig(ivf_nlist=40, ivf_nprobe=1))
    got = weak.search(q, 5)[1]
    truth = bank_of(z).search(q, 5)[1]
    expected = np.mean([len(set(g) & set(t)) / 5 for g, t in zip(got, truth)])
    assert weak.recall(q, 5) == pytest.approx(expected)
    assert weak.recall(q, 5) < 1.0


@pytest.mark.parametrize("backend", ["faiss-flat", "hnsw", "sq-fp16", "ivf"])
def test_incremental_updates_match_a_rebuilt_index(backend):
    z = clustered(400)
    q = clustered(30, seed=2)
    grown = bank_of(z[:300], backend)
    for row in z[300:]:
        grown.add(row[None], np.ones((1, 3)), row[None], SOURCE_ONLINE)
    rebuilt = grown.with_backend(backend)
    np.testing.assert_array_equal(grown.search(q, 5)[1], rebuilt.search(q, 5)[1])
    np.testing.assert_array_equal(grown.search(q, 5)[1], bank_of(z).search(q, 5)[1])


def test_auto_measures_from_the_threshold_and_picks_an_index_at_the_recall_floor():
    from era.retrieval.index import LADDERS, RECALL_FLOOR

    z = clustered(120)
    b = bank_of(z[:99], "auto", replace(EXHAUSTIVE, auto_threshold=100))
    assert b.backend == "exact" and b.auto_choice is None  # below the threshold: nothing measured
    b.add(z[99:], np.ones((21, 3)), z[99:], SOURCE_ONLINE)
    choice, m = b.auto_choice, b.auto_measurement
    assert choice["backend"] == b.backend and choice["size"] == 120 and choice["recall_at_5"] >= RECALL_FLOOR
    assert set(m) >= {"exact", "hnsw"} and all(v["p50_ms"] > 0 for v in m.values() if "p50_ms" in v)
    if b.backend != "exact":
        field, ladder = LADDERS[b.backend]
        assert choice["setting"] == field and choice["value"] in ladder
        assert getattr(b.index_config, field) == choice["value"]
    np.testing.assert_array_equal(b.search(z[:10], 5)[1], bank_of(z).search(z[:10], 5)[1])
    b.add(z[:100], np.ones((100, 3)), z[:100], SOURCE_ONLINE)  # not yet doubled: no new measurement
    assert b.auto_choice == choice


def test_the_auto_choice_counts_distances_so_a_loaded_machine_makes_the_same_one(monkeypatch):
    import itertools

    import era.retrieval.index as choice_mod

    z = clustered(6000, dim=16)
    b = bank_of(z, "exact", IndexConfig(ivf_nlist=128))
    quiet, _, measured = choice_mod.choose_index(b)
    assert all(m["cost"] == choice_mod.DISTANCE_COST[name] * m["distances_per_query"] > 0
               for name, m in measured.items() if "cost" in m)
    ticks = itertools.count()
    noisy = np.random.default_rng(0).exponential(1e-3, 100_000).cumsum()  # every query's time a random wait
    monkeypatch.setattr(choice_mod.time, "perf_counter", lambda: float(noisy[next(ticks)]))
    loaded, _, _ = choice_mod.choose_index(b)
    assert loaded == quiet


def test_recall_counts_an_entry_as_near_as_the_kth_as_found():
    from era.retrieval.index import recall_at_k

    z = np.repeat(clustered(50), 2, axis=0)  # every latent twice: the order among equals is arbitrary
    q = z[::2] + 1e-3
    exact_d, exact_i = bank_of(z).search(q, 1)
    swapped = exact_i ^ 1  # the other copy of each nearest entry
    assert recall_at_k(swapped, q, z, exact_d) == 1.0
    assert recall_at_k(np.full_like(exact_i, -1), q, z, exact_d) == 0.0


def test_an_auto_choice_is_cached_in_the_checkpoint(tiny_checkpoint, tmp_path, monkeypatch):
    from dataclasses import replace as dc_replace

    import era.retrieval.bank

    _, ckpt, _ = tiny_checkpoint
    cfg = replace(ckpt.era, backend="auto", index=replace(ckpt.era.index, auto_threshold=100))
    bank = ckpt.bank.with_backend("auto", cfg.index)
    assert bank.auto_choice is not None
    checkpoint.save(dc_replace(ckpt, bank=bank, era=cfg), tmp_path / "ck")

    def refuse(_):
        raise AssertionError("a cached choice must not be measured again")

    monkeypatch.setattr(era.retrieval.bank, "choose_index", refuse)  # where the bank calls it
    back = checkpoint.load(tmp_path / "ck")
    assert back.bank.backend == bank.backend and back.bank.auto_choice == bank.auto_choice
    q = bank.z[:20] + 1e-3
    np.testing.assert_array_equal(back.bank.search(q, 5)[1], bank.search(q, 5)[1])


def test_indexes_persist_with_the_checkpoint_and_compressed_codes_round_trip(tiny_checkpoint, tmp_path):
    _, ckpt, _ = tiny_checkpoint
    for backend in ("sq-fp16", "hnsw"):
        c = replace_bank(ckpt, backend)
        checkpoint.save(c, tmp_path / backend)
        assert (tmp_path / backend / "index.npz").is_file()
        back = checkpoint.load(tmp_path / backend)
        assert back.bank.backend == backend
        q = ckpt.bank.z[:20] + 1e-3
        np.testing.assert_array_equal(back.bank.search(q, 5)[1], c.bank.search(q, 5)[1])
        d_exact, _ = ckpt.bank.with_backend("exact").search(q, 5)
        np.testing.assert_allclose(back.bank.search(q, 5)[0], d_exact, rtol=1e-2, atol=1e-3)


def replace_bank(ckpt, backend):
    from dataclasses import replace as dc_replace

    return dc_replace(ckpt, bank=ckpt.bank.with_backend(backend), era=replace(ckpt.era, backend=backend))


def test_mismatched_or_corrupt_index_files_are_refused(tmp_path):
    z = clustered()
    b = bank_of(z, "hnsw")
    b.save_index(tmp_path / "index.npz")
    other = bank_of(clustered(seed=5), "hnsw")
    with pytest.raises(DataFormatError, match="other latents"):
        other.load_index(tmp_path / "index.npz")
    with pytest.raises(DataFormatError, match="index of 300"):
        bank_of(z[:200], "hnsw").load_index(tmp_path / "index.npz")
    with pytest.raises(DataFormatError, match="'hnsw' index"):
        bank_of(z, "ivf").load_index(tmp_path / "index.npz")
    raw = bytearray((tmp_path / "index.npz").read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (tmp_path / "bad.npz").write_bytes(bytes(raw))
    with pytest.raises(DataFormatError):
        b.load_index(tmp_path / "bad.npz")
    with pytest.raises(InputError, match="backend"):
        KnowledgeBank(16, "annoy")
    with pytest.raises(ConfigError, match="backend"):
        ERAConfig(backend="annoy")


def test_recall_floor_refuses_or_falls_back_only_when_told():
    z = clustered(3000)
    weak = IndexConfig(ivf_nlist=64, ivf_nprobe=1, recall_floor=0.999)
    with pytest.raises(InputError, match="below the floor"):
        bank_of(z, "exact").with_backend("ivf", weak)
    b = bank_of(z, "exact").with_backend("ivf", replace(weak, fallback_to_exact=True))
    assert b.backend == "exact"


def test_replacement_keeps_capacity_and_its_documented_order():
    z = clustered(10)
    b = bank_of(z)
    b.downweight(np.array([4, 7]), 0.5)
    assert b.eviction_candidate("least-reliable") == 4  # lowest ρ, the older of two equals
    assert b.eviction_candidate("fifo") == 0
    b.replace(0, z[0] + 1, np.zeros(3), z[0], SOURCE_ONLINE, 3, 3)
    assert len(b) == 10 and b.eviction_candidate("fifo") == 1  # the replaced entry is now the newest
    b.replace(4, z[4] + 1, np.zeros(3), z[4], SOURCE_ONLINE, 3, 4)
    assert b.reliability[4] == 1.0 and b.eviction_candidate("least-reliable") == 7
    with pytest.raises(InputError, match="replacement"):
        b.eviction_candidate("random")


def test_a_grown_auto_bank_keeps_its_choice_until_it_doubles_across_saves(tiny_checkpoint, tmp_path, monkeypatch):
    """Refinement grows the bank: its checkpoint still caches the choice, so loading it does not
    measure again, as the bank in flight would not have before doubling."""
    from dataclasses import replace as dc_replace

    import era.retrieval.bank

    _, ckpt, _ = tiny_checkpoint
    cfg = replace(ckpt.era, backend="auto", index=replace(ckpt.era.index, auto_threshold=100))
    bank = ckpt.bank.with_backend("auto", cfg.index)
    choice = dict(bank.auto_choice)
    n = len(bank) // 3
    bank.add(bank.z[:n] + 1e-3, bank.action[:n], bank.z_next[:n], SOURCE_ONLINE)
    assert bank.auto_choice == choice and len(bank) < 2 * choice["size"]
    checkpoint.save(dc_replace(ckpt, bank=bank, era=cfg), tmp_path / "grown")

    def refuse(_):
        raise AssertionError("a choice made before the bank doubled must not be measured again")

    monkeypatch.setattr(era.retrieval.bank, "choose_index", refuse)  # where the bank calls it
    back = checkpoint.load(tmp_path / "grown")
    assert back.bank.auto_choice == choice and back.bank.backend == bank.backend and len(back.bank) == len(bank)
    q = bank.z[:20] + 1e-3
    np.testing.assert_array_equal(back.bank.search(q, 5)[1], bank.search(q, 5)[1])


def test_auto_judged_by_decisions_takes_an_index_whose_decisions_are_exact_searchs(tiny_checkpoint):
    from dataclasses import replace as dc_replace

    from era.retrieval.decide import decide
    from era.retrieval.index import MATCH_FLOOR
    from era.retrieval.index_match import MATCH_TOLERANCE, decision_match, probe_scenes

    _, ckpt, _ = tiny_checkpoint
    scenes = probe_scenes(32)
    assert scenes.batch_size == 32 and scenes.mask.any(axis=1).all()  # every probe decision retrieves
    cfg = replace(ckpt.era, index=replace(ckpt.era.index, auto_threshold=100))
    c = dc_replace(ckpt, era=cfg, bank=ckpt.bank.with_backend("exact", cfg.index))
    choice = c.bank.choose_auto(decision_match(c, coverage_teacher(c.era), scenes))
    assert choice["criterion"] == "decisions" and choice["match_rate"] >= MATCH_FLOOR
    assert 0.0 <= choice["recall_at_5"] <= 1.0  # still reported
    exact = dc_replace(c, bank=c.bank.with_backend("exact"))
    unverified = replace(cfg, verify=False)
    teacher = coverage_teacher(unverified)
    got, ref = decide(c, unverified, scenes, teacher=teacher).command, decide(exact, unverified, scenes, teacher=teacher).command
    assert np.mean(np.abs(got - ref).max(axis=1) <= MATCH_TOLERANCE) >= MATCH_FLOOR
    # an index that changes every decision is never taken: exact search is
    assert c.bank.choose_auto(lambda index: 0.0)["backend"] == "exact"
