"""Atomic file output: a reader (or a crash, or Ctrl-C) never sees a half-written file.

Every writer here writes a temporary file in the destination's own directory (so the final
``os.replace`` is a rename on one file system, atomic on POSIX and Windows), flushes and
fsyncs it, then renames it over the destination. A failure at any point leaves either the
old file or the new one, never a truncated mix, and removes the temporary file.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed to ``path``.

    For writers that insist on a file name (``savefig``, SB3's ``save``): write to the yielded
    path. ``suffix`` (default: ``path``'s own) keeps writers that pick a format by extension happy.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{dest.name}.tmp-", suffix=dest.suffix if suffix is None else suffix, dir=dest.parent
    )
    os.close(fd)
    tmp_path = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)  # mkstemp's 0600 would make every output private to this user
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as f:  # the writer may have closed its handle without syncing
            os.fsync(f.fileno())
        os.replace(tmp_path, dest)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"))


def json_safe(obj: Any) -> Any:
    """``obj`` with NaN and ±inf floats (also inside numpy scalars and arrays) as ``None``.

    ``json.dumps`` writes bare ``NaN``/``Infinity`` tokens, which are not JSON: other tools
    reject the file. ``null`` is what a missing number means in JSON.
    """
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def write_json(path: str | os.PathLike, obj: Any, indent: int | None = 1) -> Path:
    """Write ``obj`` as strict JSON (NaN/inf as ``null``) to ``path`` atomically."""
    return write_text(path, json.dumps(json_safe(obj), indent=indent, allow_nan=False))


def save_with(path: str | os.PathLike, save: Callable[[Path], Any], suffix: str | None = None) -> Path:
    """Call ``save(tmp_path)`` (e.g. ``fig.savefig``, ``model.save``), then rename atomically."""
    with atomic_path(path, suffix=suffix) as tmp:
        save(tmp)
    return Path(path)
