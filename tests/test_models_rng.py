"""Counter-based RNG against independent oracles.

RNG oracles: a pure-Python SplitMix64 written from the published algorithm (Steele,
Lea, Flood 2014) with its well-known first outputs for seed 0, scipy's KS tests, and
plain moment checks. Every random check uses fixed keys, so the tests are deterministic;
the tolerances are several standard errors wide so a correct generator passes for
essentially any key, while a biased or correlated one fails by a wide margin.

(The kinematics tests live in ``tests/test_models_kinematics.py``.)
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from uavtrack_env import scenarios
from uavtrack_env.models import rng, sensors, targets
from uavtrack_env.world import World

MASK64 = (1 << 64) - 1
GOLDEN = 0x9E3779B97F4A7C15
M1, M2 = 0xBF58476D1CE4E5B9, 0x94D049BB133111EB


# --------------------------------------------------------------------------- oracle
def _py_mix(z: int) -> int:
    z = ((z ^ (z >> 30)) * M1) & MASK64
    z = ((z ^ (z >> 27)) * M2) & MASK64
    return z ^ (z >> 31)


def _py_splitmix64(seed: int, n: int, skip: int = 0) -> list[int]:
    """Reference SplitMix64: ``state += golden; return mix(state)``, after ``skip`` outputs."""
    out, state = [], (seed + skip * GOLDEN) & MASK64  # skip increments of the Weyl state
    for _ in range(n):
        state = (state + GOLDEN) & MASK64
        out.append(_py_mix(state))
    return out


def _unxorshift(y: int, s: int) -> int:
    x = y
    for _ in range(64 // s + 1):
        x = y ^ (x >> s)
    return x


def _py_unmix(z: int) -> int:
    """Inverse of the SplitMix64 finaliser (used to hit the ends of [0, 1) on purpose)."""
    z = _unxorshift(z, 31)
    z = (z * pow(M2, -1, 1 << 64)) & MASK64
    z = _unxorshift(z, 27)
    z = (z * pow(M1, -1, 1 << 64)) & MASK64
    return _unxorshift(z, 30)


def _keys(*ints) -> np.ndarray:
    return np.array(ints, dtype=np.uint64)


# --------------------------------------------------------------------------- SplitMix64
def test_reference_splitmix64_known_vector():
    # the published first outputs of SplitMix64 seeded with 0 (validates the oracle itself)
    assert _py_splitmix64(0, 3) == [0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4, 0x06C45D188009454F]


@pytest.mark.parametrize("key", [0, 1, 0xDEADBEEFCAFEBABE, MASK64])
@pytest.mark.parametrize("counter", [0, 7, 4096 * 1500 + 16])
def test_uniform_matches_reference_splitmix64(key, counter):
    n = 40
    ref = _py_splitmix64(key, n, skip=counter)
    if counter < 100:  # the skip is the same as drawing and discarding
        assert ref == _py_splitmix64(key, counter + n)[counter:]
    expected = np.array([(z >> 11) * 2.0**-53 for z in ref])
    got = rng.uniform(_keys(key), np.array([counter], dtype=np.uint64), n)
    assert got.shape == (1, n)
    np.testing.assert_array_equal(got[0], expected)


def test_uniform_endpoints_are_half_open():
    # choose keys whose first draw mixes to exactly 0 and to 2^64 - 1
    k_zero = (_py_unmix(0) - GOLDEN) & MASK64
    k_ones = (_py_unmix(MASK64) - GOLDEN) & MASK64
    assert _py_mix((k_ones + GOLDEN) & MASK64) == MASK64  # the inverse is right
    u = rng.uniform(_keys(k_zero, k_ones), np.zeros(2, dtype=np.uint64), 1)[:, 0]
    assert u[0] == 0.0
    assert u[1] == 1.0 - 2.0**-53 and u[1] < 1.0


def test_uniform_moments_and_ks():
    n = 200_000
    # one long stream, and one draw from each of many keys
    long = rng.uniform(rng.keys_from_seeds([12345]), np.zeros(1, dtype=np.uint64), n)[0]
    wide = rng.uniform(rng.keys_from_seeds(range(n)), np.full(n, 4096, dtype=np.uint64), 1)[:, 0]
    for u in (long, wide):
        assert u.min() >= 0.0 and u.max() < 1.0
        se_mean = math.sqrt(1 / 12 / n)
        assert abs(u.mean() - 0.5) < 5 * se_mean
        se_var = math.sqrt(1 / 180 / n)  # Var of (U - 1/2)^2 is 1/80 - 1/144 = 1/180
        assert abs(u.var() - 1 / 12) < 5 * se_var
        assert stats.kstest(u, "uniform").pvalue > 1e-4
        # equidistribution on a 100-bin histogram
        counts = np.bincount((u * 100).astype(int), minlength=100)
        assert stats.chisquare(counts).pvalue > 1e-4


def test_normal_moments_and_ks():
    n = 200_000
    z = rng.normal(rng.keys_from_seeds([777]), np.zeros(1, dtype=np.uint64), n)[0]
    assert np.isfinite(z).all()
    assert abs(z.mean()) < 5 / math.sqrt(n)
    assert abs(z.var() - 1.0) < 5 * math.sqrt(2 / n)
    assert abs(stats.skew(z)) < 5 * math.sqrt(6 / n)
    assert abs(stats.kurtosis(z)) < 5 * math.sqrt(24 / n)
    assert stats.kstest(z, "norm").pvalue > 1e-4
    # the two halves of Box-Muller (cos and sin) are both normal and uncorrelated
    zz = rng.normal(rng.keys_from_seeds(range(50_000)), np.zeros(50_000, dtype=np.uint64), 2)
    assert stats.kstest(zz[:, 0], "norm").pvalue > 1e-4
    assert stats.kstest(zz[:, 1], "norm").pvalue > 1e-4
    assert abs(np.corrcoef(zz[:, 0], zz[:, 1])[0, 1]) < 5 / math.sqrt(50_000)


def test_normal_odd_count_is_prefix_of_even():
    keys = rng.keys_from_seeds([1, 2, 3])
    c = np.array([0, 4096, 8192], dtype=np.uint64)
    np.testing.assert_array_equal(rng.normal(keys, c, 3), rng.normal(keys, c, 4)[:, :3])


# --------------------------------------------------------------------------- independence
def test_adjacent_seeds_and_counters_are_uncorrelated():
    B, n = 64, 4000
    keys = rng.keys_from_seeds(range(B))
    assert len(set(keys.tolist())) == B
    u = rng.uniform(keys, np.zeros(B, dtype=np.uint64), n)
    lim = 5 / math.sqrt(n)
    c = np.corrcoef(u)  # envs b and b+1 (adjacent seeds)
    assert np.abs(np.diag(c, 1)).max() < lim
    assert np.abs(c[np.triu_indices(B, 1)]).mean() < 1.5 / math.sqrt(n)
    # lag-1 serial correlation inside each stream
    for b in range(0, B, 8):
        assert abs(np.corrcoef(u[b, :-1], u[b, 1:])[0, 1]) < lim
    # adjacent integer keys (not hashed) too: SplitMix64 decorrelates them
    raw = rng.uniform(np.arange(B, dtype=np.uint64), np.zeros(B, dtype=np.uint64), n)
    assert np.abs(np.diag(np.corrcoef(raw), 1)).max() < lim


def test_derived_keys_give_fresh_uncorrelated_streams():
    n = 4000
    keys = rng.keys_from_seeds([5, 6])
    d1 = rng.derive_keys(keys, np.array([1, 1]))
    d2 = rng.derive_keys(keys, np.array([2, 2]))
    assert len({*keys.tolist(), *d1.tolist(), *d2.tolist()}) == 6
    z = np.zeros(2, dtype=np.uint64)
    streams = np.concatenate([rng.uniform(k, z, n) for k in (keys, d1, d2)])
    c = np.corrcoef(streams)
    assert np.abs(c[np.triu_indices(6, 1)]).max() < 5 / math.sqrt(n)
    np.testing.assert_array_equal(rng.derive_keys(keys, 1), d1)  # deterministic


def test_step_streams_do_not_overlap():
    # one step's block of draws: truth noise, then sensor noise, then detections
    singer_draws = 2 * 3
    assert targets.TrueMotion.STREAM + singer_draws <= sensors.NOISE_STREAM
    assert sensors.NOISE_STREAM + 2 * sensors.MAX_UAVS <= sensors.DETECT_STREAM
    assert sensors.DETECT_STREAM + sensors.MAX_UAVS <= rng.STEP_STRIDE


# --------------------------------------------------------------------------- stream layout
def _draw_indices(offset: int, size: int, step: int) -> set[int]:
    """Draw indices of a stream in a step's block, by the rule of ``rng.uniform``: ``counter + k + 1``."""
    return {step * rng.STEP_STRIDE + offset + k + 1 for k in range(size)}


def test_stream_table_is_the_layout_the_modules_use():
    assert rng.STREAMS == {"truth": (0, 16), "scan": (16, 2 * 1016), "detect": (2048, 1016)}
    assert (rng.TRUTH_STREAM, rng.SCAN_STREAM, rng.DETECT_STREAM) == (0, 16, 2048)
    assert (sensors.NOISE_STREAM, sensors.DETECT_STREAM, sensors.MAX_UAVS) == (16, 2048, rng.MAX_UAVS)
    assert rng.MAX_UAVS == 1016 and rng.STEP_STRIDE == 4096 and rng.RESET_SALT == 0x5EED
    assert targets.TrueMotion.STREAM == rng.TRUTH_STREAM
    assert 2 * 3 <= rng.STREAMS["truth"][1]  # two axes of the largest (Singer) state
    rng.check_streams(rng.STREAMS)
    # by brute force: no draw index is used twice within a step or across consecutive steps
    seen: set[int] = set()
    for step in range(3):
        for offset, size in rng.STREAMS.values():
            idx = _draw_indices(offset, size, step)
            assert not idx & seen
            seen |= idx
        assert max(seen) <= (step + 1) * rng.STEP_STRIDE


def test_kernels_draw_their_streams_at_the_table_offsets():
    # the scan noise and the detections of sensors.measure are the table's streams, number for number
    B, N, sr, st, p = 64, 5, 10.0, 0.01, 0.6
    keys = rng.keys_from_seeds(range(B))
    counter = np.arange(B, dtype=np.uint64) * np.uint64(rng.STEP_STRIDE)
    g = np.random.default_rng(8)
    uav, tgt = g.uniform(-1e4, 1e4, (B, N, 2)), g.uniform(-1e4, 1e4, (B, 2))
    z, det = sensors.measure(keys, counter, uav, tgt, sr, st, p_detect=p)
    noise = rng.normal(keys, counter + np.uint64(rng.SCAN_STREAM), 2 * N)
    d = tgt[:, None, :] - uav
    r = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])
    np.testing.assert_array_equal(z[..., 0], r + sr * noise[:, 0::2])
    bearing_err = np.angle(np.exp(1j * (z[..., 1] - np.arctan2(d[..., 1], d[..., 0]))))
    np.testing.assert_allclose(bearing_err, st * noise[:, 1::2], rtol=0, atol=1e-12)
    u = rng.uniform(keys, counter + np.uint64(rng.DETECT_STREAM), N)
    np.testing.assert_array_equal(det, u < p)


def test_check_streams_rejects_bad_layouts():
    rng.check_streams({"a": (0, 16), "b": (16, 4), "c": (100, 3996)})  # touching and filling is fine
    bad = [
        ({"truth": (0, 20), "scan": (16, 8)}, r"'truth' \[0, 20\) and 'scan' \[16, \.\.\.\) overlap"),
        ({"scan": (16, 2034), "detect": (2048, 4)}, "overlap"),  # listed in either order
        ({"detect": (2048, 8), "scan": (2050, 2)}, "overlap"),
        ({"a": (4000, 97)}, "ends at draw 4097, past the step stride 4096"),
        ({"a": (-1, 4)}, "offset -1"),
        ({"a": (0, 0)}, "size 0"),
        ({"a": (0.0, 4)}, "pair of ints"),
        ({"a": (0, 4, 1)}, "pair of ints"),
    ]
    for table, match in bad:
        with pytest.raises(ValueError, match=match):
            rng.check_streams(table)
    with pytest.raises(ValueError, match="past the step stride 64"):
        rng.check_streams(rng.STREAMS, stride=64)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, rng.MAX_UAVS])
def test_reset_layout_tiles_the_reset_block(n):
    lay = rng.reset_layout(n)
    assert list(lay) == ["start_xy", "start_heading", "target_xy", "cue_xy"]
    sizes = {"start_xy": 2 * n, "start_heading": n, "target_xy": 2, "cue_xy": 2}
    start = 0
    for name, sl in lay.items():  # in order, back to back, each its own size
        assert (sl.start, sl.stop, sl.step) == (start, start + sizes[name], None)
        start = sl.stop
    assert rng.reset_draws(n) == start == 3 * n + 4


@pytest.mark.parametrize("n", [0, -1, rng.MAX_UAVS + 1, 2.0, True, "3", None])
def test_reset_layout_rejects_bad_team_sizes(n):
    with pytest.raises(ValueError, match="n_uavs"):
        rng.reset_layout(n)
    with pytest.raises(ValueError, match="n_uavs"):
        rng.reset_draws(n)


def test_world_reset_draws_follow_the_reset_layout():
    # the World's start positions, headings and true target come from the reset block as laid out
    sc = scenarios.get("random-3uav")
    N, B = sc.n_uavs, 4
    assert sc.start_jitter_xy > 0 and sc.start_jitter_heading > 0 and sc.target_jitter_xy > 0
    w = World(sc, B)
    w.reset(seeds=[5, 6, 7, 8])
    g = rng.normal(
        rng.derive_keys(rng.keys_from_seeds([5, 6, 7, 8]), rng.RESET_SALT), np.zeros(B, np.uint64), 3 * N + 4
    )
    lay = rng.reset_layout(N)
    pos = np.asarray(sc.starts)[None] + sc.start_jitter_xy * g[:, lay["start_xy"]].reshape(B, N, 2)
    np.testing.assert_allclose(w.uav_pos, pos, rtol=0, atol=1e-9)
    heading = np.asarray(sc.uav_heading0) + sc.start_jitter_heading * g[:, lay["start_heading"]]
    np.testing.assert_allclose(np.angle(np.exp(1j * (w.uav_heading - heading))), 0.0, atol=1e-12)
    txy = np.asarray(sc.target_xy0)[None] + sc.target_jitter_xy * g[:, lay["target_xy"]]
    np.testing.assert_allclose(w.target_xy, txy, rtol=0, atol=1e-9)


def test_batch_row_equals_single_env():
    keys = rng.keys_from_seeds([10, 11, 12, 13])
    counter = np.array([0, 4096, 123, 4096 * 999], dtype=np.uint64)
    U, Z = rng.uniform(keys, counter, 9), rng.normal(keys, counter, 9)
    for b in range(4):
        np.testing.assert_array_equal(U[b], rng.uniform(keys[b : b + 1], counter[b : b + 1], 9)[0])
        np.testing.assert_array_equal(Z[b], rng.normal(keys[b : b + 1], counter[b : b + 1], 9)[0])
    assert not np.array_equal(U[0], U[1])


@pytest.mark.parametrize(
    "name,over",
    [
        ("random-2uav", {"p_detect": 0.8}),
        ("maneuver-3uav", {}),
        ("random-3uav", {"target_truth": "singer", "filter_model": "singer", "p_detect": 0.9}),
    ],
)
def test_world_env_in_batch_replays_alone(name, over):
    sc = scenarios.get(name, **over)
    seeds = [101, 202, 303, 404]
    batch, alone = World(sc, 4), World(sc, 1)
    batch.reset(seeds=seeds)
    alone.reset(seeds=[seeds[2]])
    act = np.random.default_rng(0)
    for k in range(60):
        turn = act.uniform(-1, 1, (4, sc.n_uavs))
        speed = act.uniform(-1, 1, (4, sc.n_uavs))
        rb = batch.step(turn, speed)
        ra = alone.step(turn[2:3], speed[2:3])
        if k == 30:  # a new episode continues each env's own stream
            batch.reset()
            alone.reset()
        for attr in ("uav_pos", "uav_heading", "truth", "x", "P", "z", "detected"):
            np.testing.assert_array_equal(getattr(batch, attr)[2], getattr(alone, attr)[0], err_msg=attr)
        np.testing.assert_array_equal(rb[2], ra[0])
    assert not np.array_equal(batch.z[1], batch.z[2])
