"""Variant tables (uavtrack_env/variants.py): a reward, a true motion and a filter model added from
outside the package, each with one ``register`` call, run in the compiled World; the numba
internals the tables rely on are checked at import and fail loudly, naming the numba version."""

from __future__ import annotations

import ast
import re
import tomllib
import warnings
from dataclasses import replace
from pathlib import Path

import numba
import numpy as np
import pytest
from numba import njit, types
from numba.core.errors import NumbaExperimentalFeatureWarning
from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet
from packaging.version import Version

from uavtrack_env import scenarios, variants
from uavtrack_env.models import targets
from uavtrack_env.models.targets import FILTER_TABLE, TRUTH_TABLE, cv_model
from uavtrack_env.rewards import REWARD_TABLE
from uavtrack_env.variants import Param, VariantTable
from uavtrack_env.world import World


def _detections(ctx, params):
    n = 0
    for k in range(ctx.detected.shape[0]):
        if ctx.detected[k]:
            n += 1
    return float(n)


OMEGA = 0.01  # rad/s: the turn's default rate


def _turn_step(ctx, params, out, aux_out):
    # exact coordinated turn at rate w (its parameter): the velocity rotates by w dt, the position
    # follows the arc; aux[0] counts the steps (an extra state the entry keeps)
    w, dt, truth = params[0], ctx.dt, ctx.truth
    c, s = np.cos(w * dt), np.sin(w * dt)
    vx, vy = truth[1], truth[4]
    out[0] = truth[0] + (s * vx - (1.0 - c) * vy) / w
    out[3] = truth[3] + ((1.0 - c) * vx + s * vy) / w
    out[1] = c * vx - s * vy
    out[4] = s * vx + c * vy
    out[2] = out[5] = 0.0
    aux_out[0] = ctx.aux[0] + 1.0


def _turn_init(truth, aux, *, motion, keys):
    # start the turn from the scenario's position, heading north at the same speed; aux[0] = 100
    speed = np.hypot(truth[:, 1], truth[:, 4])
    truth[:, 1], truth[:, 4] = 0.0, speed
    aux[:, 0] = 100.0


TURN_PARAMS = (Param("omega", OMEGA, 1e-6, 1.0, unit="rad/s", help="turn rate"),)


def _fast_cv(dt, *, q, alpha, sigma2, schedule):
    return cv_model(dt, 25.0 * q)


@pytest.fixture
def user_variants():
    """Register one variant of each kind, as a user's module would, and remove them afterwards."""
    REWARD_TABLE.register("detections", _detections, doc="number of UAVs that detected the target")
    TRUTH_TABLE.register(
        "turn", _turn_step, doc="coordinated turn", params=TURN_PARAMS, init=_turn_init, aux_states=1, noise_draws=0
    )
    FILTER_TABLE.register("cv_fast", doc="CV with 25x the process noise", build=_fast_cv)
    yield
    REWARD_TABLE.unregister("detections")
    TRUTH_TABLE.unregister("turn")
    FILTER_TABLE.unregister("cv_fast")


def _run(sc, B=3, decisions=40, seed=7):
    w = World(sc, B)
    w.reset(seeds=[seed + b for b in range(B)])
    g = np.random.default_rng(0)
    out = []
    for _ in range(decisions):
        turn, speed = g.uniform(-1, 1, (2, 1, sc.n_uavs))  # the same commands for every env
        w.step(np.repeat(turn, B, axis=0), np.repeat(speed, B, axis=0))
        out.append((w.last_reward.copy(), w.detected.copy(), w.truth.copy(), w.x.copy()))
    return w, out


def test_names_and_codes_come_from_the_tables(user_variants):
    assert scenarios.REWARDS == REWARD_TABLE.names and scenarios.REWARDS[-1] == "detections"
    assert scenarios.TRUTHS == TRUTH_TABLE.names and "turn" in scenarios.TRUTHS
    assert scenarios.FILTERS == FILTER_TABLE.names and "cv_fast" in scenarios.FILTERS
    assert targets.TRUTH_CODES["turn"] == len(TRUTH_TABLE) - 1
    # the built-in codes never move
    assert REWARD_TABLE.codes["info_gain"] == 0 and TRUTH_TABLE.codes["cv"] == 0


def test_a_reward_added_from_outside_runs_in_the_compiled_step(user_variants):
    sc = replace(scenarios.get("paper-3uav"), reward="detections", p_detect=0.6, reward_scale=0.5)
    _, out = _run(sc)
    n_det = np.array([d.sum(axis=1) for _, d, _, _ in out])  # (decisions, B): the last step's scans
    rewards = np.array([r for r, _, _, _ in out])
    np.testing.assert_array_equal(rewards, 0.5 * n_det)
    assert 0 < n_det.mean() < 3  # p_detect 0.6: both detections and misses were exercised


@pytest.mark.parametrize("omega", [OMEGA, 0.02])
def test_a_true_motion_added_from_outside_turns_the_target(user_variants, omega):
    sc = scenarios.get("paper-2uav", target_truth="turn", **({} if omega == OMEGA else {"target_truth.omega": omega}))
    assert sc.truth_params == ({} if omega == OMEGA else {"omega": omega})
    w, out = _run(sc, decisions=60)
    truth = np.array([tr for _, _, tr, _ in out])  # (decisions, B, 6)
    v0 = np.array([0.0, np.linalg.norm(sc.target_velocity0)])  # the entry's initial-state hook: north
    speed = np.hypot(truth[..., 1], truth[..., 4])
    np.testing.assert_allclose(speed, np.linalg.norm(v0), rtol=1e-12)
    # on a circle of radius |v|/w about a fixed centre: centre = p + (-vy, vx)/w
    cx = truth[..., 0] - truth[..., 4] / omega
    cy = truth[..., 3] + truth[..., 1] / omega
    np.testing.assert_allclose(cx - cx[:1], 0.0, atol=1e-6)
    np.testing.assert_allclose(cy - cy[:1], 0.0, atol=1e-6)
    turned = np.arctan2(truth[-1, 0, 4], truth[-1, 0, 1]) - np.arctan2(v0[1], v0[0])
    t_end = w.t[0] * sc.dt
    assert turned == pytest.approx(omega * t_end, rel=1e-9)
    # the entry's own state: 100 at reset (its hook), one more per step
    assert w.truth_aux.shape == (3, 1) and (w.truth_aux[:, 0] == 100.0 + w.t).all()
    w.reset(seeds=[1, 2, 3])
    assert (w.truth_aux[:, 0] == 100.0).all() and (w.truth[:, 1] == 0.0).all()


def test_a_reward_parameter_is_declared_validated_and_read_by_the_entry():
    def weighted(ctx, params):
        return params[0] * ctx.time + params[1]

    REWARD_TABLE.register(
        "weighted_time",
        weighted,
        doc="weight * time + offset",
        params=(Param("weight", 2.0, 0.0, 10.0, unit="1/s", help="per second"), Param("offset", 0.0, -5.0, 5.0)),
    )
    try:
        rows = {r[0]: r for r in REWARD_TABLE.param_rows()}
        assert rows["reward.weight"][1:4] == ("2", "1/s", "[0, 10]")
        base = scenarios.get("paper-2uav", reward="weighted_time")
        assert base.reward_params == {}
        sc = scenarios.get(base, **{"reward.offset": -1.5})
        assert sc.reward_params == {"offset": -1.5}
        assert scenarios.get(sc, **{"reward.weight": 3}).reward_params == {"offset": -1.5, "weight": 3}
        assert scenarios.get(sc, reward="info_gain").reward_params == {}  # another entry: its own defaults
        for params, (wt, off) in (({}, (2.0, 0.0)), ({"offset": -1.5}, (2.0, -1.5)), ({"weight": 0.5}, (0.5, 0.0))):
            w = World(replace(base, reward_params=params))
            w.reset(seeds=[4])
            for k in range(1, 4):
                assert w.step(np.zeros((1, 2)), np.zeros((1, 2)))[0] == wt * k * base.dt + off
        with pytest.raises(ValueError, match=r"reward\.weight=11.*outside \[0, 10\]"):
            scenarios.get(base, **{"reward.weight": 11})
        with pytest.raises(ValueError, match=r"reward\.weight='a'.*must be a number"):
            scenarios.get(base, **{"reward.weight": "a"})
        with pytest.raises(ValueError, match="has no parameter 'wieght'.*did you mean 'weight'"):
            scenarios.get(base, **{"reward.wieght": 1})
        with pytest.raises(ValueError, match="'info_gain' has no parameter 'weight'.*no parameters"):
            scenarios.get("paper-2uav", **{"reward.weight": 1})
        with pytest.raises(ValueError, match="dotted key.*starts with one of target_truth, reward"):
            scenarios.get("paper-2uav", **{"rewrd.weight": 1})
        assert scenarios.parse_overrides(["reward.weight=2"]) == {"reward.weight": 2}
    finally:
        REWARD_TABLE.unregister("weighted_time")


def test_parameter_declarations_are_checked_when_registered():
    with pytest.raises(ValueError, match="default=5.*lie in"):
        Param("k", 5.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="identifier"):
        Param("a b", 0.0)
    with pytest.raises(ValueError, match="declares a parameter twice"):
        REWARD_TABLE.register("twice", _detections, doc="d", params=(Param("k", 0.0), Param("k", 1.0)))
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['aux_states'\]"):
        REWARD_TABLE.register("opt", _detections, doc="d", aux_states=1)
    assert "twice" not in REWARD_TABLE and "opt" not in REWARD_TABLE


def test_a_user_variant_replays_bit_for_bit_alone_and_in_a_batch(user_variants):
    sc = replace(scenarios.get("paper-2uav"), target_truth="turn", reward="detections", filter_model="cv_fast")
    _, batch = _run(sc, B=3, seed=11)
    _, alone = _run(sc, B=1, seed=12)
    for (r3, d3, t3, x3), (r1, d1, t1, x1) in zip(batch, alone):
        assert r3[1] == r1[0] and (d3[1] == d1[0]).all()
        assert (t3[1] == t1[0]).all() and (x3[1] == x1[0]).all()


def test_a_filter_model_added_from_outside_is_what_the_world_filters_with(user_variants):
    sc = replace(scenarios.get("paper-2uav"), filter_model="cv_fast")
    w = World(sc)
    np.testing.assert_array_equal(w.motion_model.Q, 25.0 * cv_model(sc.dt, sc.q_cv).Q)
    np.testing.assert_array_equal(w.motion_model.F, cv_model(sc.dt, sc.q_cv).F)


def test_user_variants_leave_the_built_in_numbers_alone(user_variants):
    sc = scenarios.get("paper-2uav")
    _, with_user = _run(sc)
    REWARD_TABLE.unregister("detections")
    try:
        _, without = _run(sc)
    finally:
        REWARD_TABLE.register("detections", _detections, doc="number of UAVs that detected the target")
    for a, b in zip(with_user, without):
        for u, v in zip(a, b):
            np.testing.assert_array_equal(u, v)


def test_a_world_keeps_the_table_it_was_built_with(user_variants):
    sc = replace(scenarios.get("paper-2uav"), reward="detections")
    w = World(sc)
    w.reset(seeds=[3])
    REWARD_TABLE.unregister("detections")
    try:
        w.step(np.zeros((1, 2)), np.zeros((1, 2)))
        assert w.last_reward[0] == w.detected.sum()
        with pytest.raises(ValueError, match="reward"):
            replace(sc)  # the scenario no longer validates
    finally:
        REWARD_TABLE.register("detections", _detections, doc="number of UAVs that detected the target")


def test_unknown_names_and_bad_entries_are_refused_early(user_variants):
    with pytest.raises(ValueError, match="target_truth.*'trun'.*did you mean 'turn'"):
        TRUTH_TABLE["trun"]
    with pytest.raises(ValueError, match="reward=.*must be one of"):
        replace(scenarios.get("paper-2uav"), reward="detection")
    with pytest.raises(ValueError, match="already registered"):
        REWARD_TABLE.register("detections", _detections, doc="again")
    with pytest.raises(ValueError, match="built in"):
        REWARD_TABLE.unregister("info_gain")
    with pytest.raises(ValueError, match="needs a one-line doc"):
        REWARD_TABLE.register("x", _detections, doc="")
    other = njit(types.float64(types.float64))(lambda v: v)
    with pytest.raises(ValueError, match="compiled for"):
        REWARD_TABLE.register("wrong_signature", other, doc="a scalar function")
    with pytest.raises(ValueError, match="no compiled function"):
        FILTER_TABLE.register("with_kernel", _detections, doc="filters have none", build=_fast_cv)
    assert "wrong_signature" not in REWARD_TABLE and "x" not in REWARD_TABLE


def test_a_table_snapshot_holds_the_entries_it_points_into():
    t = VariantTable("demo", "demo", types.float64(types.float64))
    t.register("double", lambda v: 2.0 * v, doc="twice")
    snap = t.addresses()
    assert snap.addresses.shape == (1, 2) and not snap.addresses.flags.writeable
    assert (snap.addresses > 0).all() and snap.keep[0](3.0) == 6.0


# -- the mechanism fails loudly ---------------------------------------------------------------
def test_the_import_time_self_test_passes_on_this_numba():
    variants.self_test()  # MechanismError otherwise; it also ran at import


def test_a_renamed_function_struct_member_fails_at_once_naming_the_numba_version(monkeypatch):
    monkeypatch.setattr(variants, "FUNCTION_STRUCT", (*variants.FUNCTION_STRUCT, "renamed_addr"))
    msg = rf"renamed_addr.*numba {re.escape(numba.__version__)}.*pip install 'numba>=0\.61,<0\.69'"
    with pytest.raises(variants.MechanismError, match=msg):
        variants.function_caster(types.float64(types.float64))


def test_entry_points_of_an_uncompiled_or_other_signature_function_fail_clearly():
    sig = types.float64(types.float64)
    with pytest.raises(variants.MechanismError, match="entry points.*numba"):
        variants.entry_points(lambda v: v, sig)
    other = njit(types.float64(types.int64))(lambda v: 1.0 * v)
    with pytest.raises(variants.MechanismError, match="entry points"):
        variants.entry_points(other, sig)
    jit_addr, c_addr = variants.entry_points(njit(sig)(lambda v: v), sig)
    assert jit_addr > 0 and c_addr > 0 and jit_addr != c_addr


def test_no_warning_is_filtered_for_the_process_and_none_arises_where_an_entry_is_called():
    assert not any(issubclass(f[2], NumbaExperimentalFeatureWarning) for f in warnings.filters)
    sig = types.float64(types.float64)
    table = VariantTable("demo", "demo", sig)
    table.register("triple", lambda v: 3.0 * v, doc="three times")
    cast = variants.function_caster(sig)

    def call(addresses, code, v):  # the kernels' pattern (rewards.reward_one)
        return cast(addresses[code, 0], addresses[code, 1])(v)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert njit(call)(table.addresses().addresses, 0, 2.0) == 6.0  # compiled here, uncached
    assert not [w for w in caught if issubclass(w.category, NumbaExperimentalFeatureWarning)]


def test_pyproject_pins_numba_to_the_tested_range_and_this_numba_is_in_it():
    deps = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]
    pins = [d for d in deps["dependencies"] if Requirement(d).name == "numba"]
    assert pins == [f"numba{variants.TESTED_NUMBA}"]
    assert Version(numba.__version__) in SpecifierSet(variants.TESTED_NUMBA)


def test_a_borrowed_view_reads_and_writes_the_array_and_holds_no_reference():
    import sys

    @njit
    def through_borrow(a):
        v = variants.borrow(a)
        v[1] = 7.0  # writes reach the array
        pair = (v, v)  # a record of borrowed views: no reference counts
        return pair[0][0] + pair[1][1] + v.shape[0]

    a = np.array([1.0, 2.0, 3.0])
    before = sys.getrefcount(a)
    assert through_borrow(a) == 1.0 + 7.0 + 3 and a[1] == 7.0
    assert sys.getrefcount(a) == before
    with pytest.raises(Exception, match="borrow"):
        njit(lambda x: variants.borrow(x))(1.0)  # arrays only


def test_an_optional_compiled_function_is_compiled_where_given_and_none_where_not():
    sig = types.float64(types.float64)
    table = VariantTable("thing", "thing", sig, functions={"grad": sig}, optional_functions={"hess": sig})

    def f(x):
        return 2.0 * x

    plain = table.register("plain", f, doc="no hessian", grad=f)
    full = table.register("full", f, doc="with a hessian", grad=f, hess=lambda x: 0.0 * x + 3.0)
    assert table["plain"].options["hess"] is None
    assert table["full"].options["hess"](1.0) == 3.0 and table["full"].options["hess"].signatures == [(types.float64,)]
    assert plain(2.0) == full(2.0) == 4.0
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['hessian'\].*'grad', 'hess'"):
        table.register("typo", f, doc="misspelt", grad=f, hessian=f)
    with pytest.raises(ValueError, match="needs a function with signature"):
        table.register("bad", f, doc="not callable", grad=f, hess=3.0)


#: calls that allocate an array (or a record of arrays) a kernel owns for the call
_ALLOCATORS = {"empty", "zeros", "ones", "full", "empty_like", "zeros_like", "filter_scratch"}


def _base_name(node):
    while isinstance(node, (ast.Attribute, ast.Subscript)):
        node = node.value
    return node.id if isinstance(node, ast.Name) else None


def _unheld_borrows(source: str) -> dict[str, set[str]]:
    """Per function of ``source``: the arrays it allocates, borrows and never passes to
    ``_hold``. numba frees a local at its last use, so a borrowed view of one outliving that use
    reads (and writes) freed memory: the heap corruption of 37588ce (issue 23 note)."""
    found = {}
    for fn in ast.walk(ast.parse(source)):
        if not isinstance(fn, ast.FunctionDef):
            continue
        allocated, borrowed, held = set(), set(), set()
        for node in ast.walk(fn):
            if isinstance(node, ast.Assign):
                pairs = []
                for target in node.targets:
                    if isinstance(target, ast.Tuple) and isinstance(node.value, ast.Tuple):
                        pairs += zip(target.elts, node.value.elts)
                    else:
                        pairs.append((target, node.value))
                for target, value in pairs:
                    func = value.func if isinstance(value, ast.Call) else None
                    name = getattr(func, "attr", getattr(func, "id", None))
                    if isinstance(target, ast.Name) and name in _ALLOCATORS:
                        allocated.add(target.id)
            elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                names = {_base_name(a) for a in node.args} - {None}
                if node.func.id == "borrow":
                    borrowed |= names
                elif node.func.id == "_hold":
                    held |= names
        if (borrowed & allocated) - held:
            found[fn.name] = (borrowed & allocated) - held
    return found


def test_every_array_a_kernel_allocates_and_borrows_is_held_to_the_end():
    root = Path(variants.__file__).parent
    sources = {p: p.read_text() for p in sorted(root.rglob("*.py")) if "borrow(" in p.read_text()}
    assert root / "world.py" in sources  # the step kernel borrows: the scan sees it
    assert {str(p.relative_to(root)): _unheld_borrows(s) for p, s in sources.items()} == {
        str(p.relative_to(root)): {} for p in sources
    }
    # the check finds the bug it exists for: 37588ce borrowed the prediction's owners, dropped
    # their last use and so let numba free them mid-kernel
    broken = (root / "world.py").read_text().replace("_hold(x_pred, P_pred)", "_hold(P_pred, P_pred)")
    assert _unheld_borrows(broken) == {"_advance_envs": {"x_pred"}}
