"""Plugins: a user's own modules (variants, policies) loaded by every command line and worker.

A plugin is any importable module. Importing it is all that happens: at import it registers
its variants (``REWARD_TABLE.register``, ``TRUTH_TABLE.register``, ...; docs/contributing.md,
"Adding a variant") and defines its ``baselines.Policy`` subclasses (run as ``module:Class``).
There are two ways to load one:

- **On the command line**: ``--plugin MODULE`` (repeatable) on every CLI that builds scenarios
  (``baselines.leaderboard``, ``baselines.reproduce``, ``baselines.consistency``,
  ``training.train_ppo``, ``training.train_rllib``); the module must be importable, e.g. its
  folder on ``PYTHONPATH``.
- **As an installed entry point**: a distribution that declares

      [project.entry-points."uavtrack.plugins"]
      mine = "mypkg.variants"

  in its ``pyproject.toml`` is loaded by every CLI without ``--plugin`` (and by
  :func:`load_plugins` in a script). The value names a module; ``mypkg.variants:obj`` imports
  the same module and calls nothing. ``UAVTRACK_DISABLE_PLUGIN_AUTOLOAD=1`` turns the automatic
  loading off (``--plugin`` still works), as ``PYTEST_DISABLE_PLUGIN_AUTOLOAD`` does for pytest.

Worker processes (the leaderboard's process pool and Ray tasks, ``baselines.backends``) import
exactly the modules the parent loaded, in the same order, before they build any scenario
(:func:`init_worker`). A plugin that fails to import there fails the run with the worker's
traceback in the message (:class:`PluginError`), instead of a pool that just dies.

Before a plugin is imported, its numba cache is checked against its sources and the name it is
imported under (:func:`guard_cache`, ``numba_cache.refresh_module``): the same stale-cache guard
``uavtrack_env`` and ``baselines`` get at import. ``VariantTable.register`` applies it too, to a
module that registers a variant without being loaded as a plugin.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import importlib.util
import os
import sys
import traceback
from collections.abc import Iterable
from pathlib import Path

from .numba_cache import refresh_module

#: The entry-point group a distribution declares its plugins in.
ENTRY_POINT_GROUP = "uavtrack.plugins"
#: Set (to anything but "" or "0") to skip the entry-point plugins; ``--plugin`` still loads.
DISABLE_AUTOLOAD_ENV = "UAVTRACK_DISABLE_PLUGIN_AUTOLOAD"

_HERE = Path(__file__).resolve().parent
#: Our own packages: their caches are guarded by their own ``__init__`` (numba_cache.refresh).
_OWN = (_HERE, _HERE.parent / "baselines")

_loaded: dict[str, None] = {}  # module names loaded through load_plugins, in order (an ordered set)
_guarded: set[str] = set()
_autoloaded = False
_worker_error: str | None = None


class PluginError(ImportError):
    """A plugin module was found but raised while being imported (the message holds its traceback
    when the import ran in a worker process; in this process it is chained as the cause)."""


def add_plugin_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--plugin MODULE`` (repeatable) to ``parser``; pass ``args.plugin`` to :func:`load_plugins`."""
    parser.add_argument(
        "--plugin",
        action="append",
        default=[],
        metavar="MODULE",
        help="import MODULE (dotted name, importable from sys.path / PYTHONPATH) before anything is built, "
        "here and in every worker, so the variants and policies it registers can be named; repeatable. "
        f"Installed '{ENTRY_POINT_GROUP}' entry points load without it (unless {DISABLE_AUTOLOAD_ENV}=1) "
        "(default: %(default)s)",
    )


def parse_args(parser: argparse.ArgumentParser, argv=None) -> argparse.Namespace:
    """``parser.parse_args(argv)``, then :func:`load_plugins` of its ``--plugin`` modules (and the
    entry points), before the caller builds anything; a name that is no module is a usage error
    (exit status 2), a plugin that raises while importing a :class:`PluginError` with its traceback."""
    args = parser.parse_args(argv)
    try:
        load_plugins(args.plugin)
    except ValueError as e:
        parser.error(str(e))
    return args


def check_name(name) -> str:
    """``name`` if it is a dotted module name, else ``ValueError`` naming it (a path gets a hint)."""
    if not isinstance(name, str):
        raise ValueError(f"a plugin is a module name (str), got {name!r}")
    if name.endswith(".py") or "/" in name or "\\" in name:
        stem = Path(name).stem
        raise ValueError(
            f"plugin {name!r} is a file path; give the module name instead (e.g. {stem!r}) "
            "with its folder on PYTHONPATH"
        )
    if not name or not all(part.isidentifier() for part in name.split(".")):
        raise ValueError(f"plugin {name!r} is not a module name (dotted Python identifiers, e.g. 'mypkg.variants')")
    return name


def autoload_disabled() -> bool:
    """True when :data:`DISABLE_AUTOLOAD_ENV` asks to skip the entry-point plugins."""
    return os.environ.get(DISABLE_AUTOLOAD_ENV, "").strip() not in ("", "0")


def entry_point_plugins() -> list[str]:
    """The modules the installed distributions declare in :data:`ENTRY_POINT_GROUP`, each once,
    in discovery order (``[]`` when :func:`autoload_disabled`)."""
    if autoload_disabled():
        return []
    out: dict[str, None] = {}
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        module = ep.value.partition(":")[0].strip()
        try:
            out[check_name(module)] = None
        except ValueError as e:
            dist = getattr(ep.dist, "name", "?")
            raise ValueError(f"entry point {ep.name!r} of {dist!r} in group {ENTRY_POINT_GROUP!r}: {e}") from None
    return list(out)


def load_plugins(names: Iterable[str] = (), *, autoload: bool = True) -> tuple[str, ...]:
    """Import the entry-point plugins (once per process, unless ``autoload`` is False or
    :func:`autoload_disabled`), then the modules ``names``, each once; returns :func:`loaded`.

    Every name is checked before anything is imported: ``ValueError`` for one that is not a
    module name or names no module on ``sys.path``; :class:`PluginError` (chained to the
    original exception) for a module that raises while importing.
    """
    global _autoloaded
    if isinstance(names, str):
        names = [names]  # one module, not its characters
    names = [check_name(n) for n in names]
    todo = []
    if autoload and not _autoloaded:
        todo += entry_point_plugins()
    todo += names
    for name in todo:
        try:
            missing = name not in _loaded and name not in sys.modules and _find(name) is None
        except Exception:  # a parent package that raises while importing: reported below
            missing = False
        if missing:
            raise ValueError(
                f"plugin {name!r}: no module of that name on sys.path (put its folder on PYTHONPATH; "
                f"sys.path[0] is {sys.path[0]!r})"
            )
    if autoload:
        _autoloaded = True
    for name in todo:
        if name in _loaded:
            continue
        try:
            guard_cache(name)
            importlib.import_module(name)
        except Exception as e:
            how = "" if name in names else f" (an entry point; {DISABLE_AUTOLOAD_ENV}=1 skips those)"
            raise PluginError(f"plugin {name!r}{how} failed to import: {type(e).__name__}: {e}", name=name) from e
        _loaded[name] = None
    return loaded()


def loaded() -> tuple[str, ...]:
    """The modules :func:`load_plugins` imported in this process, in order (what workers import)."""
    return tuple(_loaded)


def _find(name: str):
    try:
        return importlib.util.find_spec(name)
    except (ImportError, ValueError):  # a parent package missing or not a package
        return None


def _origin(name: str) -> Path | None:
    """The source file module ``name`` is (or will be) imported from, without importing it."""
    mod = sys.modules.get(name)
    if mod is not None:
        spec = getattr(mod, "__spec__", None)
        origin = spec.origin if spec is not None and spec.has_location else getattr(mod, "__file__", None)
    else:
        spec = _find(name)
        origin = spec.origin if spec is not None and spec.has_location else None
    if not origin or not str(origin).endswith(".py"):
        return None  # a namespace package, a built-in, an extension module
    return Path(origin).resolve()


def guard_cache(module: str) -> bool:
    """Drop the numba cache of a user's ``module`` if its sources, ours, or the name it is imported
    under changed since it was written (``numba_cache.refresh_module``); True when it dropped it.

    The unit is the outermost regular package on the module's dotted path (its whole folder), or
    the module's own file where that path holds only namespace packages. Our own packages are
    skipped: they guard themselves at import. Checked once per unit and process.
    """
    parts = module.split(".")
    for k in range(1, len(parts) + 1):
        name = ".".join(parts[:k])
        origin = _origin(name)
        if origin is None:
            if k == 1 and name not in sys.modules and _find(name) is None:
                return False  # nothing to guard: the import itself will say so
            continue
        if name in _guarded or any(origin.is_relative_to(own) for own in _OWN):
            return False
        _guarded.add(name)
        return refresh_module(origin, name, *_OWN)
    return False


def init_worker(names: Iterable[str]) -> None:
    """Worker-process start: import the parent's plugins ``names`` (no entry-point discovery: the
    parent's list already holds those it loaded). A failure is kept, with its traceback, for
    :func:`check_worker` to raise in the first task, where the parent sees it."""
    global _worker_error
    try:
        load_plugins(names, autoload=False)
    except Exception:
        _worker_error = f"in worker process {os.getpid()}:\n{traceback.format_exc()}"


def check_worker() -> None:
    """Raise :class:`PluginError` with the worker's traceback if :func:`init_worker` failed."""
    if _worker_error is not None:
        raise PluginError(f"a plugin failed to import {_worker_error}")
