"""numba's cache of ERA's kernels is keyed on their sources: an edit to a kernel module, or to a module
a kernel reads from, compiles them afresh instead of flying a stale callee."""

import os
import shutil
import time
from pathlib import Path

import era
from era import kernel_cache

PACKAGE = Path(era.__file__).parent


def test_the_kernel_modules_are_the_ones_that_define_kernels():
    defining = {str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py") if "numba.njit" in p.read_text()}
    assert set(kernel_cache.KERNEL_MODULES) == defining


def _copy(tmp_path):
    root = tmp_path / "era"
    for rel in kernel_cache.digest_modules():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(PACKAGE / rel, root / rel)
    (root / "cli").mkdir()
    (root / "cli" / "main.py").write_text("print('not read by any kernel')\n")
    return root


def test_the_digest_moves_with_a_kernel_module_or_what_it_imports_and_not_otherwise(tmp_path):
    root = _copy(tmp_path)
    before = kernel_cache.sources_digest(root)
    assert before == kernel_cache.sources_digest(PACKAGE)  # paths and bytes, not where the package lies
    assert "codes.py" in kernel_cache.digest_modules(root)  # the type codes the kernels compare against
    (root / "cli" / "main.py").write_text("print('edited')\n")
    assert kernel_cache.sources_digest(root) == before
    for rel in ("forecast/search.py", "codes.py"):
        text = (root / rel).read_text()
        (root / rel).write_text(text + "\n# edited\n")
        assert kernel_cache.sources_digest(root) != before, rel
        (root / rel).write_text(text)
    assert kernel_cache.sources_digest(root) == before


def test_configure_points_numba_at_the_digests_folder_and_leaves_a_users_choice(tmp_path, monkeypatch):
    import numba.core.config

    monkeypatch.setattr(numba.core.config, "CACHE_DIR", numba.core.config.CACHE_DIR)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    assert kernel_cache.configure() is None and os.environ["NUMBA_CACHE_DIR"] == str(tmp_path / "mine")
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    path = kernel_cache.configure()
    assert path == tmp_path / "cache" / "era" / "numba" / kernel_cache.sources_digest() and path.is_dir()
    assert os.environ["NUMBA_CACHE_DIR"] == str(path) == numba.core.config.CACHE_DIR


def test_pruning_keeps_recent_folders_and_never_touches_foreign_ones(tmp_path):
    root = tmp_path / "numba"
    old = time.time() - 3 * kernel_cache.IN_USE_S
    folders = [root / f"{i:016x}" for i in range(kernel_cache.KEEP + 4)]
    for i, p in enumerate(folders):
        p.mkdir(parents=True)
        os.utime(p, (old - i, old - i))  # folders[0] the most recently used
    recent = root / ("f" * 16)
    recent.mkdir()
    foreign = root / "my-notes"
    foreign.mkdir()
    os.utime(foreign, (old - 100, old - 100))
    removed = kernel_cache.prune(root, keep=folders[-1].name)
    assert set(removed) == set(folders[kernel_cache.KEEP - 1:-1])  # the recent one takes a kept place
    assert folders[-1].is_dir() and recent.is_dir() and foreign.is_dir()
    assert all(p.is_dir() for p in folders[:kernel_cache.KEEP - 1])
