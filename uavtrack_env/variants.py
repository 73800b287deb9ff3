"""Variant tables: one place that owns each named variant of a model (docs/contributing.md).

A *variant* is one interchangeable piece of the simulator that a scenario names by a string:
a team reward (``Scenario.reward``), a true target motion (``Scenario.target_truth``), a filter
motion model (``Scenario.filter_model``). Each kind has one :class:`VariantTable`; an entry
owns the name, its documentation, its compiled per-env function (for the kinds the step kernel
calls) and whatever Python-side builder it needs. The scenario's list of valid names, the
integer code the kernel branches on and the kernel's function table are all read from the
table, so adding a variant is one ``register`` call, from inside the package or outside it::

    from uavtrack_env.rewards import REWARD_TABLE

    from uavtrack_env.variants import Param

    @REWARD_TABLE.register(
        "detections",
        doc="number of UAVs that detected the target, times a weight",
        params=(Param("weight", 1.0, 0.0, 1e6, help="reward per detection"),),
    )
    def detections(ctx, params):
        return params[0] * float(ctx.detected.sum())

What an entry sees: one record of what it may read (``rewards.RewardContext``,
``targets.TruthContext``: states, actions, time, per-UAV values) and its own ``float64``
parameter array, in the order of its :class:`Param` declarations. A new entry that needs more
touches only itself; a value the record lacks is one field there. Parameters are never module
globals: numba's disk cache would freeze a global's value into the compiled entry. A scenario
sets them by name (``Scenario.reward_params``, or ``--set reward.weight=2`` and
``parallel_env(..., **{"reward.weight": 2})``, which ``scenarios.get`` turns into that field),
validated against the declaration like a ``Scenario`` field; an unset parameter takes its
default.

How the kernel calls an entry: every entry of a table is compiled for the table's one numba
signature, and the step kernel receives the table's compiled entry points as an ``(entries, 2)``
int64 array of addresses (:meth:`VariantTable.addresses`) plus the selected entry's code; inside
the kernel :func:`function_caster`'s intrinsic turns a row back into a first-class function
(``numba.types.FunctionType``) and calls it. Why addresses and not the functions themselves:
numba types a tuple of functions in Python on every call (35-270 us measured, against a 12 us
decision), while an int64 array goes through its C fast path; and the kernel's type does not
depend on the table at all, so its on-disk cache serves every table and an entry defined in a
user's module runs at compiled speed with no kernel recompile. The call is indirect (not
inlined), which costs nanoseconds against a step of microseconds.

Failing loudly: the mechanism uses numba internals (the member names of numba's first-class
function struct, ``CompileResult.library.get_pointer_to_function`` and the ``fndesc`` symbol
names), so :func:`self_test` runs at import and calls a two-entry table the way the kernel does;
any difference is a :class:`MechanismError` naming the installed numba and :data:`TESTED_NUMBA`,
the range ``pyproject.toml`` pins, instead of a compile error deep inside numba or a crash.
numba labels the first-class function type experimental and warns when it unifies function
types (a tuple of functions, a variable bound to two of them); no kernel here does that (a cold
compile of every kernel warns nothing), so no warning is filtered.

A World takes a snapshot of the table (codes and functions) when it is built, so registering or
removing entries later never changes a World that exists. Worker processes (the leaderboard's
pool, Ray) import the package afresh: register user variants in a plugin
(``uavtrack_env.plugins``), which every worker imports before it builds a scenario. A user's
entry is compiled with numba's disk cache; ``register`` first drops that cache where it was
compiled from other sources or under another import name (``plugins.guard_cache``).
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numba
import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.core.typing.templates import Signature
from numba.extending import intrinsic

from . import plugins

#: The numba releases this mechanism was tested with (pyproject.toml pins the same range: 0.61.2
#: and 0.68.1 pass the variant and reward tests; 0.59 and 0.60 name the struct's members ``addr``
#: and ``pyaddr`` and have no ``jit_addr``). It relies on numba internals, checked at import by
#: :func:`self_test`.
TESTED_NUMBA = ">=0.61,<0.69"
#: The members of numba's first-class function struct that :func:`function_caster` fills (numba's
#: ``FunctionModel``; ``jit_addr``, the entry point that propagates exceptions, since numba 0.61).
FUNCTION_STRUCT = ("c_addr", "py_addr", "jit_addr")


class MechanismError(RuntimeError):
    """The installed numba does not support the way the step kernel calls table entries."""


def _mechanism_error(what: str) -> MechanismError:
    return MechanismError(
        f"uavtrack_env.variants: {what}. The variant tables call compiled entries through numba "
        f"internals tested with numba {TESTED_NUMBA}; this is numba {numba.__version__}. "
        f"Install a tested numba: pip install 'numba{TESTED_NUMBA}'"
    )


def function_caster(signature: Signature) -> Callable:
    """A compiled ``as_function(jit_addr, c_addr)`` that turns a row of
    :meth:`VariantTable.addresses` into a callable of type ``FunctionType(signature)``.

    The row holds the entry's numba entry point (called with numba's calling convention, so an
    exception in the entry propagates) and its C wrapper, the two addresses numba itself stores
    when it passes a compiled function as an argument. The entries stay alive because the table
    (and every World's snapshot of it, :class:`TableSnapshot`) holds them.
    """
    fn_type = types.FunctionType(signature)
    _check_function_struct(fn_type)

    @intrinsic
    def as_function(typingctx, jit_addr, c_addr):
        def codegen(context, builder, sig, args):
            f = cgutils.create_struct_proxy(fn_type)(context, builder)
            vp = context.get_value_type(types.voidptr)
            f.jit_addr = builder.inttoptr(args[0], vp)
            f.c_addr = builder.inttoptr(args[1], vp)
            f.py_addr = ir.Constant(vp, None)
            return f._getvalue()

        return fn_type(types.int64, types.int64), codegen

    return as_function


@intrinsic
def borrow(typingctx, arr):
    """``borrow(a)``, in compiled code: a view of array ``a`` that holds no reference (its NRT
    meminfo and parent are null), for the records the kernel passes to table entries.

    Why: numba counts references atomically for every array put into a record and for every
    member of a record passed to a compiled call; with a dozen arrays per record and three
    records per env-step that cost ~0.5 us per env-step (measured: a record of three arrays
    through a table entry, 250 ns a call, borrowed 55 ns). A borrowed view is valid while ``a``
    is: take it only of arrays the caller holds for the whole call (the step kernel's state and
    scratch), and never return or store it. numba frees a local array after its *last use*, and a
    borrowed view is not a use: a kernel that borrows an array it allocated must use the owner
    after the view's last read (``world._hold``), or the view reads and writes freed memory (a
    heap corruption that surfaced as crashes in unrelated tests; ``tests/test_variants.py``
    checks every module's borrows for a hold).
    """
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, sig, args):
        src = context.make_array(sig.args[0])(context, builder, value=args[0])
        out = context.make_array(sig.return_type)(context, builder)
        for name in ("nitems", "itemsize", "data", "shape", "strides"):
            setattr(out, name, getattr(src, name))
        out.meminfo = cgutils.get_null_value(out.meminfo.type)
        out.parent = cgutils.get_null_value(out.parent.type)
        return out._getvalue()

    return arr(arr), codegen


def _check_function_struct(fn_type) -> None:
    """``MechanismError`` unless numba's struct for ``fn_type`` has the void-pointer members
    :func:`function_caster` fills: a renamed member would otherwise fail deep inside a compile."""
    import numba.experimental.function_type  # noqa: F401  (registers the struct's data model)
    from numba.core.datamodel import default_manager

    try:
        model = default_manager.lookup(fn_type)
        found = {name: model.get_member_fe_type(name) for name in FUNCTION_STRUCT}
    except Exception as e:
        raise _mechanism_error(
            f"numba's first-class function struct lacks the members {FUNCTION_STRUCT} ({e!r})"
        ) from e
    wrong = {n: t for n, t in found.items() if t != types.voidptr}
    if wrong:
        raise _mechanism_error(f"numba's first-class function struct members {wrong} are not void pointers")


def entry_points(fn, signature) -> tuple[int, int]:
    """The two addresses of compiled ``fn``'s ``signature`` overload that :func:`function_caster`
    takes: its numba entry point and its C wrapper (``MechanismError`` where numba keeps them
    under other names)."""
    try:
        cres = fn.overloads[tuple(signature.args)]
        lib, desc = cres.library, cres.fndesc
        out = (
            lib.get_pointer_to_function(desc.llvm_func_name),
            lib.get_pointer_to_function(desc.llvm_cfunc_wrapper_name),
        )
    except (AttributeError, KeyError, TypeError) as e:
        raise _mechanism_error(f"cannot read a compiled function's entry points ({e!r})") from e
    if not all(isinstance(a, int) and a > 0 for a in out):
        raise _mechanism_error(f"a compiled function's entry points are {out}, not addresses")
    return out


@dataclass(frozen=True)
class TableSnapshot:
    """A table's entry points as a World (or a ``TrueMotion``) took them: ``addresses``
    ``(entries, 2)`` int64 for the kernel, ``keep`` the compiled entries they point into (held so
    that removing an entry from the table later cannot free code a World still calls)."""

    addresses: np.ndarray
    keep: tuple


@dataclass(frozen=True)
class Param:
    """One parameter an entry declares: its ``name`` (set as ``<field>.<name>``, e.g.
    ``reward.weight``), ``default``, the closed bounds ``[lo, hi]`` it is validated inside, its
    ``unit`` and a one-line ``help``. Every parameter is a float: the entry reads it from its
    parameter array (``params[k]`` for the k-th declared one)."""

    name: str
    default: float
    lo: float = -math.inf
    hi: float = math.inf
    unit: str = ""
    help: str = ""

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"a parameter needs an identifier for its name, got {self.name!r}")
        for what in ("default", "lo", "hi"):
            v = getattr(self, what)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or math.isnan(v):
                raise ValueError(f"parameter {self.name!r}: {what}={v!r} must be a number")
        if not self.lo <= self.default <= self.hi or not math.isfinite(self.default):
            raise ValueError(
                f"parameter {self.name!r}: default={self.default!r} must be finite and lie in [{self.lo}, {self.hi}]"
            )

    def check(self, value, where: str) -> float:
        """``value`` as a float, or ``ValueError`` naming ``where`` (e.g. ``reward.weight``) and the value."""
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise ValueError(f"{where}={value!r} must be a number")
        if math.isnan(value) or not self.lo <= value <= self.hi:
            raise ValueError(f"{where}={value!r} is outside [{self.lo:g}, {self.hi:g}] ({self.help or self.name})")
        return float(value)

    def bounds(self) -> str:
        """``[lo, hi]`` in words, for listings."""
        return f"[{self.lo:g}, {self.hi:g}]"


@dataclass(frozen=True)
class Variant:
    """One entry of a :class:`VariantTable`.

    Attributes:
        name: what a scenario writes (``Scenario.reward = name``).
        code: the entry's index in its table: the number the compiled kernel branches on.
        doc: one line for ``--help`` texts and docs.
        kernel: the compiled per-env function (``None`` for kinds the kernel does not call).
        build: the Python-side builder (``None`` where the kind needs none).
        builtin: True for the package's own entries, which cannot be removed.
        params: the entry's :class:`Param` declarations, in the order of its parameter array.
        options: the kind's other per-entry settings (the table's ``options``, with their
            defaults filled in; e.g. a true motion's ``init`` hook and ``aux_states``).
    """

    name: str
    code: int
    doc: str
    kernel: Any = None
    build: Callable | None = None
    builtin: bool = False
    params: tuple = ()
    options: dict = field(default_factory=dict)

    def param(self, name: str) -> Param:
        """The declaration of parameter ``name``; ``ValueError`` naming the entry's parameters."""
        for p in self.params:
            if p.name == name:
                return p
        known = [p.name for p in self.params]
        close = difflib.get_close_matches(str(name), known, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        listed = f"its parameters are {', '.join(known)}" if known else "it has no parameters"
        raise ValueError(f"{self.name!r} has no parameter {name!r}{hint}: {listed}")

    def param_values(self, given=None, where: str = "") -> np.ndarray:
        """The entry's parameter array: ``given`` (``{name: value}``, validated) over the defaults."""
        given = dict(given or {})
        prefix = f"{where}." if where else ""
        for k in given:
            self.param(k)
        out = np.array([p.check(given[p.name], prefix + p.name) if p.name in given else p.default for p in self.params])
        return np.ascontiguousarray(out, dtype=np.float64).reshape(len(self.params))


@dataclass
class VariantTable:
    """The named variants of one kind (``"reward"``, ``"true motion"``, ``"filter model"``).

    ``signature``: the numba signature every entry's kernel is compiled for (``None`` for kinds
    with no compiled function); ``field``: the ``Scenario`` field that names an entry, for error
    messages.
    """

    kind: str
    field: str
    signature: Any = None
    #: the kind's per-entry settings beyond the function, builder and parameters, with defaults
    options: dict = field(default_factory=dict)
    #: options that are compiled functions besides the kernel: ``{option: numba signature}``; an
    #: entry must give each (a plain function, compiled here like the kernel)
    functions: dict = field(default_factory=dict)
    #: compiled-function options an entry may leave out: ``{option: numba signature}``; compiled
    #: here where given, None where not (e.g. a sensor's planning pair, which only RHO reads)
    optional_functions: dict = field(default_factory=dict)
    _entries: dict[str, Variant] = field(default_factory=dict, repr=False)

    def register(
        self,
        name: str,
        kernel: Callable | None = None,
        *,
        doc: str,
        build: Callable | None = None,
        builtin: bool = False,
        params=(),
        **options,
    ) -> Callable:
        """Add the variant ``name``; usable as a decorator on the kernel's Python function.

        ``kernel``: a plain Python function with the table's signature (it is compiled here with
        ``njit(signature, cache=True, error_model="numpy")``; without the on-disk cache where the
        function has no source file, as in a notebook), or an already compiled numba
        function whose one signature is the table's. Returns the compiled function.
        ``build``: the entry's Python-side builder (see the table's owner for its arguments).
        ``params``: the entry's :class:`Param` declarations; ``options``: the kind's settings
        (:attr:`options` names them).
        Raises ``ValueError`` for a taken or empty name, a missing or extra kernel, a kernel
        compiled for another signature, a parameter declared twice or an unknown option.
        """
        if not isinstance(name, str) or not name.strip() or name != name.strip():
            raise ValueError(f"a {self.kind} variant needs a non-empty name without edge spaces, got {name!r}")
        if name in self._entries:
            raise ValueError(f"{self.kind} variant {name!r} is already registered")
        if not isinstance(doc, str) or not doc.strip():
            raise ValueError(f"{self.kind} variant {name!r} needs a one-line doc")
        params = tuple(params)
        if not all(isinstance(p, Param) for p in params):
            raise ValueError(
                f"{self.kind} variant {name!r}: params must be variants.Param declarations, got {params!r}"
            )
        if len({p.name for p in params}) != len(params):
            raise ValueError(f"{self.kind} variant {name!r} declares a parameter twice: {[p.name for p in params]}")
        known = {*self.options, *self.functions, *self.optional_functions}
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(
                f"{self.kind} variant {name!r}: unknown option(s) {unknown}; {self.kind} entries take "
                f"{sorted(known) or 'none'}"
            )
        missing = sorted(set(self.functions) - set(options))
        if missing:
            raise ValueError(f"{self.kind} variant {name!r} needs the compiled function(s) {missing}")
        opts = {**dict.fromkeys(self.optional_functions), **self.options, **options}

        def add(fn):
            compiled = self._compile(name, fn, builtin)
            for option, sig in self.functions.items():
                opts[option] = self._compile(f"{name}.{option}", opts[option], builtin, sig)
            for option, sig in self.optional_functions.items():
                if opts[option] is not None:
                    opts[option] = self._compile(f"{name}.{option}", opts[option], builtin, sig)
            self._entries[name] = Variant(name, len(self._entries), doc, compiled, build, builtin, params, opts)
            return compiled

        if self.signature is None:
            if kernel is not None:
                raise ValueError(f"{self.kind} variants have no compiled function; got one for {name!r}")
            add(None)
            return None
        return add if kernel is None else add(kernel)

    def _compile(self, name: str, fn, builtin: bool = False, signature=None):
        signature = self.signature if signature is None else signature
        if signature is None:
            return None
        if fn is None or not callable(fn):
            raise ValueError(f"{self.kind} variant {name!r} needs a function with signature {signature}")
        if hasattr(fn, "py_func"):  # a numba dispatcher: it must be compiled for exactly our signature
            sigs = [tuple(s) for s in fn.signatures]
            if sigs != [tuple(signature.args)]:
                raise ValueError(
                    f"{self.kind} variant {name!r} is compiled for {fn.signatures}, not {signature}; "
                    "pass the plain Python function and the table compiles it"
                )
            return fn
        if not builtin and getattr(fn, "__module__", None):
            # a user's module: drop a numba cache compiled from other sources (or under another
            # import name) before this compile loads it, as our own packages do at import
            plugins.guard_cache(fn.__module__)
        try:
            return njit(signature, cache=True, error_model="numpy")(fn)
        except RuntimeError as e:  # defined in a notebook, a REPL or ``python -c``: no file to cache beside
            if "no locator available" not in str(e):
                raise
            return njit(signature, error_model="numpy")(fn)

    def unregister(self, name: str) -> None:
        """Remove a variant that was not built in (tests and notebooks); Worlds built already keep it.

        The codes of the entries after it move down by one, which is safe because each World
        reads codes and functions once, when it is built.
        """
        entry = self[name]
        if entry.builtin:
            raise ValueError(f"{self.kind} variant {name!r} is built in and cannot be removed")
        del self._entries[name]
        for k, (n, e) in enumerate(list(self._entries.items())):
            if e.code != k:
                self._entries[n] = replace(e, code=k)

    def __getitem__(self, name: str) -> Variant:
        try:
            return self._entries[name]
        except (KeyError, TypeError):
            raise ValueError(self.unknown(name)) from None

    def __contains__(self, name) -> bool:
        return isinstance(name, str) and name in self._entries

    def __iter__(self):
        return iter(self._entries.values())

    def __len__(self) -> int:
        return len(self._entries)

    def unknown(self, name) -> str:
        """The error message for a name that is not in the table (with the closest match)."""
        close = difflib.get_close_matches(str(name), self.names, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        return f"{self.field} must be one of {self.names}, got {name!r}{hint}"

    @property
    def names(self) -> tuple[str, ...]:
        """The registered names, in code order."""
        return tuple(self._entries)

    @property
    def codes(self) -> dict[str, int]:
        """``name -> code`` (a copy)."""
        return {n: e.code for n, e in self._entries.items()}

    def kernels(self) -> tuple:
        """The compiled functions in code order."""
        return tuple(e.kernel for e in self._entries.values())

    def addresses(self, function: str | None = None) -> TableSnapshot:
        """The compiled entry points in code order, as the step kernel takes them (row = code):
        of the entries' kernels, or of their compiled option ``function`` (:attr:`functions`)."""
        if function is None:
            if self.signature is None:
                raise ValueError(f"{self.kind} variants have no compiled functions")
            fns, sig = self.kernels(), self.signature
        elif function in self.functions:
            fns, sig = tuple(e.options[function] for e in self._entries.values()), self.functions[function]
        else:
            raise ValueError(
                f"{self.kind} entries have no compiled function {function!r}; they have {list(self.functions)}"
            )
        out = np.empty((len(fns), 2), dtype=np.int64)
        for k, fn in enumerate(fns):
            out[k] = entry_points(fn, sig)
        out.flags.writeable = False  # a wrong address is a crash, not an error
        return TableSnapshot(out, fns)

    def describe(self) -> str:
        """``name: doc`` lines, one per entry (for ``--help`` texts and docs)."""
        return "\n".join(f"{e.name}: {e.doc}" for e in self._entries.values())

    def param_rows(self) -> list[tuple[str, str, str, str, str]]:
        """``(field.name, default, unit, bounds, help)`` per declared parameter of every entry
        (``python -m uavtrack_env.settings`` lists them)."""
        return [
            (f"{self.field}.{p.name}", f"{p.default:g}", p.unit, p.bounds(), f"[{e.name}] {p.help}")
            for e in self._entries.values()
            for p in e.params
        ]


# -- the import-time self-test ---------------------------------------------------------------
_PROBE_SIGNATURE = types.float64(types.float64)


def _probe_twice(v):
    if v < 0.0:
        raise ValueError("negative")
    return 2.0 * v


def _probe_plus_one(v):
    return v + 1.0


_as_probe = function_caster(_PROBE_SIGNATURE)


@njit(cache=True, error_model="numpy")
def _probe_call(addresses, code, v):
    return _as_probe(addresses[code, 0], addresses[code, 1])(v)


def self_test() -> None:
    """Check, at import, the numba internals the tables rely on, with a two-entry table called the
    way the step kernel calls one: the function struct's members, the entry points, the selected
    entry's result and an exception raised inside an entry. ``MechanismError`` naming the numba
    version on any difference, instead of a compile error deep inside numba or a crash later."""
    table = VariantTable("self-test entry", "self_test", _PROBE_SIGNATURE)
    try:
        table.register("twice", _probe_twice, doc="2 v", builtin=True)
        table.register("plus_one", _probe_plus_one, doc="v + 1", builtin=True)
        snap = table.addresses()
        got = (_probe_call(snap.addresses, 0, 3.0), _probe_call(snap.addresses, 1, 3.0))
    except MechanismError:
        raise
    except Exception as e:
        raise _mechanism_error(f"a compiled call through a table entry fails ({type(e).__name__}: {e})") from e
    if got != (6.0, 4.0):
        raise _mechanism_error(f"entries 0 and 1 of a test table return {got} for 3.0, not (6.0, 4.0)")
    try:
        _probe_call(snap.addresses, 0, -1.0)
    except ValueError:
        pass
    else:
        raise _mechanism_error("an exception raised inside a table entry does not reach the caller")


self_test()
