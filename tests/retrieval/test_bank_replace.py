"""Replacing entries of a full bank: tombstones in FAISS indexes, checked against rebuilt ones."""

import numpy as np
import pytest

from era.artifacts.io import content_hash, save_arrays
from era.config import replace
from era.errors import DataFormatError
from era.retrieval import checkpoint
from era.retrieval.bank import INDEX_KIND, SOURCE_EXPERT, SOURCE_ONLINE, KnowledgeBank
from era.retrieval.config import IndexConfig

APPROX = IndexConfig(hnsw_ef_search=32, ivf_nlist=8, ivf_nprobe=3, pq_m=4, rerank_factor=8)
#: indexes that miss neighbours (fresh recall@5 0.98 to 0.995 here), so recall is a real measurement
WEAK = IndexConfig(hnsw_m=16, hnsw_ef_search=20, ivf_nlist=16, ivf_nprobe=3, pq_m=4, rerank_factor=8)
NEVER_COMPACT = 1e9


def clustered(n, dim=16, seed=0):
    rng = np.random.default_rng(seed)
    centres = np.random.default_rng(99).normal(size=(6, dim)) * 3
    return (centres[rng.integers(0, 6, n)] + rng.normal(size=(n, dim))).astype(np.float32)


def bank_of(z, backend, index):
    b = KnowledgeBank(z.shape[1], backend, index)
    b.add(z, np.ones((len(z), 3)), z, SOURCE_EXPERT, 0, np.arange(len(z)))
    return b


def replaced_bank(backend, index, n=400, replaces=300, seed=0):
    """A bank of ``n`` after ``replaces`` random replacements (rows may repeat); with the latents
    replaced away (no longer in the bank) and, per row, its last new latent."""
    rng = np.random.default_rng(seed)
    b = bank_of(clustered(n, seed=seed), backend, index)
    new = clustered(replaces, seed=seed + 1) + rng.normal(0, 0.3, (replaces, 16)).astype(np.float32)
    old, latest = [], {}
    for row, z in zip(rng.integers(0, n, replaces), new):
        old.append(b.z[row].copy())
        b.replace(int(row), z, np.zeros(3), z, SOURCE_ONLINE, 1, int(row))
        latest[int(row)] = z
    old = np.array(old)
    gone = old[~(old[:, None, :] == b.z[None]).all(-1).any(1)]
    return b, gone, latest


@pytest.mark.parametrize("compact", [0.25, NEVER_COMPACT])
@pytest.mark.parametrize("backend", ["exact", "faiss-flat", "sq-fp16"])
def test_exact_indexes_after_replaces_equal_a_fresh_bank(backend, compact):
    b, _, _ = replaced_bank(backend, replace(APPROX, compact_tombstones=compact))
    for z in clustered(20, seed=5):  # growth after replacements: new rows under fresh internal ids
        b.add(z[None], np.ones((1, 3)), z[None], SOURCE_ONLINE)
        b.replace(len(b) - 1, z + 0.5, np.zeros(3), z + 0.5, SOURCE_ONLINE)
    assert len(b) == 420
    fresh = bank_of(b.z.copy(), backend, APPROX)
    q = clustered(60, seed=7)
    d, i = b.search(q, 5)
    d_ref, i_ref = fresh.search(q, 5)
    np.testing.assert_array_equal(i, i_ref)
    np.testing.assert_allclose(d, d_ref, rtol=1e-5, atol=1e-5)
    if backend != "sq-fp16":  # float16 codes may order near ties otherwise than exact search
        np.testing.assert_array_equal(i, bank_of(b.z.copy(), "exact", APPROX).search(q, 5)[1])


@pytest.mark.parametrize("compact", [0.25, NEVER_COMPACT])
@pytest.mark.parametrize("backend", ["hnsw", "ivf", "ivf-pq"])
def test_approximate_indexes_after_replaces_keep_recall_and_never_return_the_old(backend, compact):
    b, gone, latest = replaced_bank(backend, replace(WEAK, compact_tombstones=compact), n=1200, replaces=900)
    if compact == NEVER_COMPACT:  # three ids in seven are tombstones
        assert b._index.dead == 900 and b._index.index.ntotal == 2100
    q = clustered(200, seed=7)
    assert b.recall(q, 5) >= 0.95
    d, i = b.search(q, 5)
    assert (i >= 0).all() and np.isfinite(d).all()  # exactly k live neighbours, nearest first
    assert (np.diff(d, axis=1) >= -1e-5).all()
    if backend != "ivf-pq":  # flat codes: the distance is the one to the row's current latent
        np.testing.assert_allclose(d, ((b.z[i] - q[:, None]) ** 2).sum(-1), rtol=1e-4, atol=1e-4)
    d_old, _ = b.search(gone, 1)
    assert (d_old[:, 0] > 1e-6).all()  # a replaced latent is never found
    rows = np.array(list(latest))
    d_new, i_new = b.search(np.array([latest[r] for r in rows]), 1)
    np.testing.assert_array_equal(i_new[:, 0], rows)  # every new latent is its own nearest neighbour
    np.testing.assert_allclose(d_new[:, 0], 0.0, atol=1e-5)


def test_replace_adds_one_vector_instead_of_rebuilding():
    b = bank_of(clustered(200), "hnsw", APPROX)
    ix, index = b._index, b._index.index
    builds = ix.builds
    for n in range(1, 6):
        z = clustered(1, seed=100 + n)[0]
        b.replace(n, z, np.zeros(3), z, SOURCE_ONLINE)
        assert b._index is ix and ix.index is index and ix.builds == builds
        assert index.ntotal == 200 + n and ix.dead == n and len(b) == 200


def test_compaction_rebuilds_once_tombstones_exceed_the_fraction():
    b = bank_of(clustered(100), "ivf", replace(APPROX, compact_tombstones=0.25))
    ix = b._index
    builds = ix.builds
    new = clustered(30, seed=3)
    for n, z in enumerate(new[:25]):
        b.replace(n, z, np.zeros(3), z, SOURCE_ONLINE)
    assert ix.builds == builds and ix.dead == 25 and ix.index.ntotal == 125  # 25 is not more than 25% of 100
    b.replace(25, new[25], np.zeros(3), new[25], SOURCE_ONLINE)
    assert ix.builds == builds + 1 and ix.dead == 0 and ix.index.ntotal == 100 and ix.rows is None
    np.testing.assert_array_equal(b.search(new[:26], 1)[1][:, 0], np.arange(26))
    every = bank_of(clustered(50), "faiss-flat", replace(APPROX, compact_tombstones=0.0))
    builds = every._index.builds
    every.replace(0, new[0], np.zeros(3), new[0], SOURCE_ONLINE)  # 0: the old rebuild on every replace
    assert every._index.builds == builds + 1 and every._index.index.ntotal == 50


@pytest.mark.parametrize("backend", ["faiss-flat", "hnsw", "ivf-pq"])
def test_index_with_tombstones_round_trips(backend, tmp_path):
    cfg = replace(APPROX, compact_tombstones=NEVER_COMPACT)
    b, _, _ = replaced_bank(backend, cfg, replaces=150)
    b.save(tmp_path / "bank.npz")
    b.save_index(tmp_path / "index.npz")
    back = KnowledgeBank.load(tmp_path / "bank.npz", backend, index=cfg)
    back.load_index(tmp_path / "index.npz")
    assert back._index.dead == b._index.dead == 150 and back._index.index.ntotal == 550
    q = clustered(50, seed=7)
    for got, want in zip(back.search(q, 5), b.search(q, 5)):
        np.testing.assert_array_equal(got, want)
    z = clustered(1, seed=50)[0]  # and it goes on replacing where it left off
    back.replace(3, z, np.zeros(3), z, SOURCE_ONLINE)
    assert back.search(z[None], 1)[1][0, 0] == 3 and back._index.index.ntotal == 551


def test_version_1_index_files_load_and_bad_maps_are_refused(tmp_path):
    b = bank_of(clustered(300), "hnsw", APPROX)
    meta = {"backend": "hnsw", "size": 300, "dim": 16, "z_sha256": content_hash({"z": b.z})}
    blob = b._index.serialize()
    save_arrays(tmp_path / "v1.npz", INDEX_KIND, 1, {"index": blob}, meta)
    old = bank_of(clustered(300), "hnsw", APPROX)
    old.load_index(tmp_path / "v1.npz")
    assert old._index.rows is None
    q = clustered(20, seed=4)
    np.testing.assert_array_equal(old.search(q, 5)[1], b.search(q, 5)[1])
    for bad in (np.zeros(300, np.int64), np.r_[np.arange(299), 300], np.r_[np.arange(299), -2],
                np.arange(300.0), np.arange(300)[None]):
        save_arrays(tmp_path / "bad.npz", INDEX_KIND, 2, {"index": blob, "rows": bad}, meta)
        with pytest.raises(DataFormatError, match="map to bank rows"):
            old.load_index(tmp_path / "bad.npz")
    save_arrays(tmp_path / "v9.npz", INDEX_KIND, 9, {"index": blob}, meta)
    with pytest.raises(DataFormatError, match="version 9, this ERA reads version 1 or 2"):
        old.load_index(tmp_path / "v9.npz")


def test_checkpoint_keeps_a_replaced_index_and_auto_switch_replaces(tiny_checkpoint, tmp_path):
    from dataclasses import replace as dc_replace

    _, ckpt, _ = tiny_checkpoint
    bank = ckpt.bank.with_backend("hnsw")
    dim, rng = bank.dim, np.random.default_rng(0)
    for row in rng.integers(0, len(bank), 20):
        z = bank.z[row] + rng.normal(0, 0.1, dim).astype(np.float32)
        bank.replace(int(row), z, np.zeros(3), z, SOURCE_ONLINE)
    c = dc_replace(ckpt, bank=bank, era=replace(ckpt.era, backend="hnsw"))
    checkpoint.save(c, tmp_path / "ck")
    back = checkpoint.load(tmp_path / "ck")
    assert back.bank._index.dead == bank._index.dead > 0
    q = bank.z[:30] + 1e-3
    np.testing.assert_array_equal(back.bank.search(q, 5)[1], bank.search(q, 5)[1])
    auto = bank_of(clustered(6000), "exact", replace(APPROX, auto_threshold=100))
    auto.choose_auto(lambda index: 1.0)  # every decision kept: HNSW at its cheapest efSearch counts fewest distances
    assert auto.backend == "hnsw"
    z = clustered(1, seed=8)[0]
    auto.replace(7, z, np.zeros(3), z, SOURCE_ONLINE)
    assert auto.search(z[None], 1)[1][0, 0] == 7
    other = auto.with_backend("exact")  # other backends are built from the live entries only
    np.testing.assert_array_equal(other.search(auto.z[:10], 5)[1], auto.search(auto.z[:10], 5)[1])


def test_soak_on_another_index_and_for_a_wall_time(tiny_checkpoint, tmp_path):
    from era.artifacts.io import read_json
    from era.errors import InputError
    from era.eval.perf.soak import FORMAT, VERSION, soak

    path, _, _ = tiny_checkpoint
    r = soak(path, 2, tmp_path / "a", index="hnsw", max_steps=40, progress=False)
    assert r["index"] == "hnsw" and r["episodes"] == len(r["rows"]) == 2 and r["minutes"] is None
    assert all(row["tombstones"] >= 0 for row in r["rows"]) and (tmp_path / "a" / "soak.png").is_file()
    assert read_json(tmp_path / "a" / "soak.json", FORMAT, VERSION, "soak")["rows"] == r["rows"]
    timed = soak(path, None, tmp_path / "b", max_steps=20, progress=False, minutes=1e-4)
    assert timed["episodes"] == 1 and timed["max_episodes"] is None  # the time is checked after each episode
    with pytest.raises(InputError, match="index"):
        soak(path, 1, tmp_path / "c", index="annoy")
    with pytest.raises(InputError, match="episodes"):
        soak(path, None, tmp_path / "c")
