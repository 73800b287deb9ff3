"""Keep numba's on-disk cache in step with the sources it was compiled from.

numba caches each compiled function beside its source file and, when it loads one, checks only
that file's time stamp. The step kernel in ``world.py`` calls (and inlines) the models of
``models/``: after an edit to ``models/filters.py`` alone, or a ``git pull`` that changes only
it, numba would go on loading a kernel compiled from the old filter, with no error. That is a
filter silently running the wrong code.

:func:`refresh` closes the gap for a package: it hashes the package's sources (and those of the
packages it depends on) and, when the hash differs from the one stamped in the package's
``__pycache__`` the last time, deletes the package's numba cache files (``*.nbi``, ``*.nbc``)
before anything is loaded from them. Reading the sources costs about a millisecond at import.
Nothing is done where numba caches elsewhere (``NUMBA_CACHE_DIR`` set) or the tree is read-only.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from pathlib import Path

STAMP = "numba-sources.sha256"


def sources_digest(*packages: Path) -> str:
    """SHA-256 over the ``.py`` files of ``packages`` (relative paths and contents, sorted)."""
    h = hashlib.sha256()
    for root in packages:
        root = Path(root)
        for path in sorted(root.rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            h.update(f"{root.name}/{path.relative_to(root).as_posix()}\0".encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def refresh(package: Path, *depends_on: Path) -> bool:
    """Delete ``package``'s numba cache files if its sources or its dependencies' changed since the
    last call; returns True when it deleted them. Safe to call from many processes at once: a
    deleted cache is a recompile, never a wrong load."""
    package = Path(package)
    return _refresh(package / "__pycache__" / STAMP, lambda: sources_digest(package, *depends_on), package.rglob)


def refresh_module(origin: Path, name: str, *depends_on: Path) -> bool:
    """:func:`refresh` for a user's module imported as ``name`` from the file ``origin``.

    A package (``origin`` its ``__init__.py``) is refreshed whole; a single-file module only its
    own cache files (``__pycache__/<stem>.*.nbi``, ``.nbc``). The import name is part of the
    stamp because numba's cache records it: a cache written while the file was imported under
    another name (``rewards`` against ``mypkg.rewards``) fails to load with "No module named ...".
    """
    origin = Path(origin)
    if origin.name == "__init__.py":
        root = origin.parent
        changed = _refresh(
            root / "__pycache__" / STAMP, lambda: f"{name}\0{sources_digest(root, *depends_on)}", root.rglob
        )
    else:
        root, cache = origin, origin.parent / "__pycache__"

        def digest() -> str:
            h = hashlib.sha256(f"{name}\0{sources_digest(*depends_on)}\0".encode())
            h.update(origin.read_bytes())
            return h.hexdigest()

        changed = _refresh(
            cache / f"{origin.stem}.{STAMP}", digest, lambda pattern: cache.glob(f"{origin.stem}.{pattern}")
        )
    if changed:
        # files of an enclosing package imported under a shorter name (a subfolder put on
        # sys.path): that package's stamp no longer describes its caches, so it is voided
        for up in root.parents:
            if not (up / "__init__.py").exists():
                break
            with contextlib.suppress(OSError):
                (up / "__pycache__" / STAMP).unlink(missing_ok=True)
    return changed


def _refresh(stamp: Path, digest, cache_files) -> bool:
    """Drop ``cache_files(pattern)`` for ``*.nbi``/``*.nbc`` unless ``stamp`` holds ``digest()``."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return False
    try:
        value = digest()
        if stamp.exists() and stamp.read_text().strip() == value:
            return False
        # nested stamps go too: they describe cache files deleted here
        for pattern in ("*.nbi", "*.nbc", f"*{STAMP}"):
            for f in cache_files(pattern):
                f.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        tmp = stamp.with_name(f"{stamp.name}.{os.getpid()}.tmp")
        tmp.write_text(value + "\n")
        os.replace(tmp, stamp)
        return True
    except OSError:  # a read-only install: numba itself then caches elsewhere or not at all
        return False
