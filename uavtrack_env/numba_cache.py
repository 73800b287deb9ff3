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
    if os.environ.get("NUMBA_CACHE_DIR"):
        return False
    package = Path(package)
    try:
        digest = sources_digest(package, *depends_on)
        stamp = package / "__pycache__" / STAMP
        if stamp.exists() and stamp.read_text().strip() == digest:
            return False
        for pattern in ("*.nbi", "*.nbc"):
            for f in package.rglob(pattern):
                f.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        tmp = stamp.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(digest + "\n")
        os.replace(tmp, stamp)
        return True
    except OSError:  # a read-only install: numba itself then caches elsewhere or not at all
        return False
