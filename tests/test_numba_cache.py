"""uavtrack_env.numba_cache: a numba cache compiled from other sources is dropped at import."""

from __future__ import annotations

from pathlib import Path

import uavtrack_env
from uavtrack_env import numba_cache


def _package(tmp_path: Path, name: str, source: str) -> Path:
    pkg = tmp_path / name
    (pkg / "sub" / "__pycache__").mkdir(parents=True)
    (pkg / "__init__.py").write_text(source)
    (pkg / "sub" / "kernels.py").write_text("def f(x):\n    return x\n")
    return pkg


def _cache_files(pkg: Path) -> list[Path]:
    files = [
        pkg / "sub" / "__pycache__" / "kernels.f-1.py311.nbi",
        pkg / "sub" / "__pycache__" / "kernels.f-1.py311.1.nbc",
    ]
    for f in files:
        f.write_bytes(b"compiled")
    return files


def test_a_changed_source_or_dependency_drops_the_cache(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    pkg = _package(tmp_path, "pkg", "A = 1\n")
    dep = _package(tmp_path, "dep", "B = 1\n")
    files = _cache_files(pkg)
    assert numba_cache.refresh(pkg, dep)  # no stamp yet: whatever is there may be stale
    assert not any(f.exists() for f in files)
    files = _cache_files(pkg)
    assert not numba_cache.refresh(pkg, dep)  # same sources: the cache stays
    assert all(f.exists() for f in files)
    (dep / "sub" / "kernels.py").write_text("def f(x):\n    return 2 * x\n")  # only a dependency changed
    assert numba_cache.refresh(pkg, dep)
    assert not any(f.exists() for f in files)
    (pkg / "__pycache__" / "module.cpython-311.pyc").write_bytes(b"bytecode")
    assert not numba_cache.refresh(pkg, dep)  # bytecode is not a source
    assert (pkg / "__pycache__" / "module.cpython-311.pyc").exists()


def test_a_cache_elsewhere_is_left_to_numba(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "elsewhere"))
    pkg = _package(tmp_path, "pkg", "A = 1\n")
    files = _cache_files(pkg)
    assert not numba_cache.refresh(pkg)
    assert all(f.exists() for f in files)


def test_the_installed_package_is_stamped_with_its_own_sources():
    root = Path(uavtrack_env.__file__).resolve().parent
    stamp = root / "__pycache__" / numba_cache.STAMP
    if stamp.exists():  # absent only where the tree is read-only or numba caches elsewhere
        assert stamp.read_text().strip() == numba_cache.sources_digest(root)


def test_a_user_module_is_refreshed_by_its_source_its_dependencies_and_its_import_name(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    dep = _package(tmp_path, "dep", "B = 1\n")
    folder = tmp_path / "user"
    (folder / "__pycache__").mkdir(parents=True)
    mine, other = folder / "rewards.py", folder / "rewards_extra.py"
    mine.write_text("def f(x):\n    return x\n")
    other.write_text("def f(x):\n    return x\n")

    cache = folder / "__pycache__" / "rewards.f-1.py311.nbi"
    sibling = folder / "__pycache__" / "rewards_extra.f-1.py311.nbi"
    cache.write_bytes(b"compiled")
    sibling.write_bytes(b"compiled")
    assert numba_cache.refresh_module(mine, "rewards", dep)  # no stamp yet
    assert not cache.exists() and sibling.exists()  # only this module's cache goes
    cache.write_bytes(b"compiled")
    assert not numba_cache.refresh_module(mine, "rewards", dep)
    assert cache.exists()
    # numba's cache records the import name: the same file under another name is a stale cache
    assert numba_cache.refresh_module(mine, "user.rewards", dep)
    assert not cache.exists()
    cache.write_bytes(b"compiled")
    (dep / "sub" / "kernels.py").write_text("def f(x):\n    return 3 * x\n")  # a dependency changed
    assert numba_cache.refresh_module(mine, "user.rewards", dep)
    assert not cache.exists()
    cache.write_bytes(b"compiled")
    mine.write_text("def f(x):\n    return 4 * x\n")  # its own source changed
    assert numba_cache.refresh_module(mine, "user.rewards", dep)
    assert not cache.exists() and sibling.exists()


def test_a_user_package_is_refreshed_whole_and_a_subfolder_imported_alone_voids_its_stamp(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    pkg = _package(tmp_path, "pkg", "A = 1\n")
    init = pkg / "__init__.py"
    (pkg / "sub" / "__init__.py").write_text("")
    files = _cache_files(pkg)
    assert numba_cache.refresh_module(init, "pkg")
    assert not any(f.exists() for f in files)
    files = _cache_files(pkg)
    assert not numba_cache.refresh_module(init, "pkg")
    assert all(f.exists() for f in files)
    # pkg/sub on sys.path, imported as "sub": its caches are written under that name, so the
    # enclosing package's stamp no longer describes them and the next import as "pkg" drops them
    assert numba_cache.refresh_module(pkg / "sub" / "__init__.py", "sub")
    files = _cache_files(pkg)
    assert numba_cache.refresh_module(init, "pkg")
    assert not any(f.exists() for f in files)
