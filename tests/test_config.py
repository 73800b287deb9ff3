"""``training.config``: ``TrainConfig``'s checks, its JSON and command-line round trips, ``--help``.

In process and torch-free (the config is checked before any env or learner exists). Oracles:
the documented bounds of each option family, the two seed intervals' overlap computed by hand,
argv written here from the field values (not by the module's own option writer), and JSON.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, fields

import pytest

from training.config import MAX_ROLLOUT, TrainConfig

POSITIVE_INT = ("total_timesteps", "num_envs", "n_steps", "batch_size", "n_epochs", "eval_episodes", "env_threads")
RUN_POSITIVE_INT = ("action_repeat", "torch_threads")
NONNEG_INT = ("eval_every", "eval_seed", "checkpoint_every", "max_partners")
POSITIVE = ("learning_rate", "clip_range", "max_grad_norm")
NONNEG = ("ent_coef", "vf_coef")


def _cfg(**kw) -> TrainConfig:
    """A config whose seeds cannot overlap whatever the sizes tried (evaluation far above)."""
    return TrainConfig(**{"eval_seed": 10**9, **kw})


# -- the option families ----------------------------------------------------------------------
@pytest.mark.parametrize("name", POSITIVE_INT + RUN_POSITIVE_INT)
@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "4", None])
def test_positive_integers_refuse_zero_negatives_and_other_types(name, bad):
    with pytest.raises(ValueError, match=rf"^{name} must be a positive integer, got {bad!r}$"):
        _cfg(**{name: bad})


@pytest.mark.parametrize("name", NONNEG_INT)
@pytest.mark.parametrize("bad", [-1, 0.5, False, "0"])
def test_nonnegative_integers_refuse_negatives_and_other_types(name, bad):
    with pytest.raises(ValueError, match=rf"^{name} must be an integer >= 0, got {bad!r}$"):
        _cfg(**{name: bad})


@pytest.mark.parametrize("name", POSITIVE)
@pytest.mark.parametrize("bad", [0.0, -1e-3, math.inf, math.nan, True, "1e-3"])
def test_positive_reals_refuse_zero_negatives_and_non_finite(name, bad):
    with pytest.raises(ValueError, match=rf"^{name} must be a finite number > 0, got {bad!r}$"):
        _cfg(**{name: bad})


@pytest.mark.parametrize("name", NONNEG)
@pytest.mark.parametrize("bad", [-1e-9, math.nan, -math.inf, None])
def test_nonnegative_reals_refuse_negatives_and_non_finite(name, bad):
    with pytest.raises(ValueError, match=rf"^{name} must be a finite number >= 0, got {bad!r}$"):
        _cfg(**{name: bad})


def test_bounds_are_inclusive_where_documented():
    """gamma in (0, 1], gae_lambda in [0, 1], batch_size >= 2, log_std_init in [-10, 5], the
    zero intervals and coefficients: each edge is accepted and kept as given."""
    edges = dict(
        gamma=1.0,
        gae_lambda=0.0,
        batch_size=2,
        log_std_init=-10.0,
        ent_coef=0.0,
        vf_coef=0.0,
        eval_every=0,
        checkpoint_every=0,
        learning_rate=1e-12,
    )
    cfg = _cfg(**edges)
    assert {k: getattr(cfg, k) for k in edges} == edges
    assert _cfg(gae_lambda=1.0, log_std_init=5.0).log_std_init == 5.0


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"gamma": 0.0}, r"gamma must be in \(0, 1\], got 0.0"),
        ({"gamma": 1.0000001}, r"gamma must be in \(0, 1\], got 1.0000001"),
        ({"gamma": math.nan}, r"gamma must be in \(0, 1\], got nan"),
        ({"gae_lambda": -0.01}, r"gae_lambda must be in \[0, 1\], got -0.01"),
        ({"gae_lambda": 1.5}, r"gae_lambda must be in \[0, 1\], got 1.5"),
        ({"batch_size": 1}, r"batch_size must be >= 2 .*got 1"),
        ({"log_std_init": 5.001}, r"log_std_init must lie in \[-10, 5\] .*got 5.001"),
        ({"log_std_init": -10.5}, r"log_std_init must lie in \[-10, 5\] .*got -10.5"),
        ({"log_std_init": math.inf}, r"log_std_init must be a finite number, got inf"),
    ],
)
def test_bounded_reals_refuse_values_just_outside(kw, match):
    with pytest.raises(ValueError, match=match):
        _cfg(**kw)


@pytest.mark.parametrize(
    "net_arch,ok",
    [
        ([1], True),
        ([4096] * 16, True),
        ([], False),
        ([0], False),
        ([4097], False),
        ([8] * 17, False),
        ([64, 64.0], False),
        ([True], False),
        ((64, 64), False),  # a tuple is not the list the CLI and the JSON give
        ("64", False),
    ],
)
def test_net_arch_is_1_to_16_layers_of_1_to_4096(net_arch, ok):
    if ok:
        assert _cfg(net_arch=net_arch).net_arch == net_arch
    else:
        with pytest.raises(ValueError, match=r"net_arch must be a list of 1..16 layer sizes in 1..4096"):
            _cfg(net_arch=net_arch)


def test_scenario_reward_and_override_names_are_checked():
    with pytest.raises(ValueError, match="no_such"):
        _cfg(scenario="no_such")
    with pytest.raises(ValueError, match="no_such"):
        _cfg(eval_scenario="no_such")
    with pytest.raises(ValueError, match="not_a_reward"):
        _cfg(reward="not_a_reward")
    with pytest.raises(ValueError, match="overrides must be a dict of scenario fields, got 'p_detect=0.5'"):
        _cfg(overrides="p_detect=0.5")
    with pytest.raises(ValueError, match="p_detect"):
        _cfg(overrides={"p_detect": 1.5})  # a known field out of its range


def test_rollout_size_bound():
    """n_steps x slots <= MAX_ROLLOUT: at the bound accepted, one more transition refused.
    16 envs of random-2uav are 32 slots; one env of random-4uav is 4."""
    assert _cfg(n_steps=MAX_ROLLOUT // 32).n_slots() == 32
    with pytest.raises(
        ValueError, match=rf"n_steps=312501 x 32 slots = 10000032 transitions a rollout, more than {MAX_ROLLOUT}"
    ):
        _cfg(n_steps=MAX_ROLLOUT // 32 + 1)
    assert _cfg(scenario="random-4uav", num_envs=1, n_steps=MAX_ROLLOUT // 4).n_slots() == 4


# -- the seed overlap -----------------------------------------------------------------------------
@pytest.mark.parametrize("seed,num_envs", [(0, 16), (100, 4), (5, 1)])
def test_evaluation_seeds_overlapping_training_seeds_are_refused(seed, num_envs):
    """Training env b is seeded ``seed + b``; evaluation uses ``eval_seed .. eval_seed + eval_episodes - 1``.
    Refused exactly when the two integer intervals share a seed."""
    eval_episodes = 3
    for eval_seed in range(max(0, seed - 6), seed + num_envs + 6):
        shared = set(range(seed, seed + num_envs)) & set(range(eval_seed, eval_seed + eval_episodes))
        kw = dict(seed=seed, num_envs=num_envs, eval_seed=eval_seed, eval_episodes=eval_episodes, n_steps=8)
        if shared:
            lo, hi = eval_seed, eval_seed + eval_episodes - 1
            with pytest.raises(ValueError, match=rf"evaluation seeds {lo}..{hi} overlap the training seeds {seed}\.\."):
                TrainConfig(**kw)
        else:
            assert TrainConfig(**kw).eval_seed == eval_seed


# -- derived values ----------------------------------------------------------------------------
def test_scenario_overrides_add_the_decision_interval_and_reward():
    cfg = _cfg(overrides={"p_detect": 0.9}, action_repeat=5, reward="fim_logdet")
    assert cfg.scenario_overrides() == {"p_detect": 0.9, "action_repeat": 5, "reward": "fim_logdet"}
    assert cfg.overrides == {"p_detect": 0.9}  # unchanged


def test_a_mix_splits_the_envs_and_sizes_the_partner_slots():
    """Two scenarios of weight 1 share 6 envs 3 + 3: 3 x 2 + 3 x 4 = 18 slots; the padded
    layout defaults to the largest team less one partner slot (4 - 1 = 3)."""
    cfg = _cfg(scenario_mix="random-2uav,random-4uav", num_envs=6)
    assert cfg.mix() == {"random-2uav": 3, "random-4uav": 3}
    assert cfg.n_slots() == 18 and cfg.max_partners == 3
    weighted = _cfg(scenario_mix="random-2uav:3,random-3uav:1", num_envs=8)
    assert weighted.mix() == {"random-2uav": 6, "random-3uav": 2} and weighted.n_slots() == 6 * 2 + 2 * 3


def test_eval_scenarios_are_ordered_and_unique():
    cfg = _cfg(eval_scenario="paper-2uav", eval_also=" paper-3uav, paper-2uav,,paper-3uav,maneuver-2uav")
    assert cfg.eval_scenarios() == ["paper-2uav", "paper-3uav", "maneuver-2uav"]
    with pytest.raises(ValueError, match="no_such"):
        _cfg(eval_also="paper-3uav,no_such")


def test_partner_set_extractor_options():
    cfg = _cfg(features_extractor="partner_set", max_partners=2)
    assert cfg.features_extractor_kwargs == {"max_partners": 2, "hidden": 32}  # filled in
    assert _cfg(
        features_extractor="partner_set", max_partners=2, features_extractor_kwargs={"hidden": 7}
    ).features_extractor_kwargs == {"max_partners": 2, "hidden": 7}
    with pytest.raises(ValueError, match="features_extractor must be '' or 'partner_set', got 'mlp'"):
        _cfg(features_extractor="mlp")
    with pytest.raises(ValueError, match="needs max_partners >= 1"):
        _cfg(features_extractor="partner_set")
    with pytest.raises(ValueError, match=r"partner_set takes 'hidden' .*\['depth'\]"):
        _cfg(features_extractor="partner_set", max_partners=2, features_extractor_kwargs={"depth": 2})
    with pytest.raises(ValueError, match="without a features_extractor"):
        _cfg(features_extractor_kwargs={"hidden": 8})
    with pytest.raises(ValueError, match="features_extractor_kwargs must be a dict"):
        _cfg(features_extractor_kwargs="hidden=8")
    with pytest.raises(ValueError, match="team too large|max_partners"):
        _cfg(scenario="random-4uav", max_partners=2)  # 3 partners do not fit 2 slots


# -- JSON and the command line -------------------------------------------------------------------
CHANGED = dict(
    scenario="random-3uav",
    eval_scenario="paper-3uav",
    overrides={"p_detect": 0.9, "sigma_r": 20.0},
    action_repeat=5,
    reward="fim_logdet",
    seed=3,
    gamma=0.95,
    net_arch=[32, 16, 8],
    torch_threads=2,
    total_timesteps=5_000,
    num_envs=4,
    learning_rate=1e-4,
    n_steps=64,
    batch_size=32,
    n_epochs=2,
    gae_lambda=0.9,
    clip_range=0.1,
    ent_coef=0.01,
    vf_coef=0.25,
    max_grad_norm=1.0,
    log_std_init=-1.0,
    normalize_reward=False,
    eval_every=0,
    eval_episodes=3,
    eval_seed=5_000,
    checkpoint_every=1_000,
    out="runs/x",
    resume=True,
    env_threads=2,
    progress=False,
    scenario_mix="random-2uav:2,random-3uav",
    max_partners=3,
    features_extractor="partner_set",
    features_extractor_kwargs={"hidden": 16},
    init_from="ppo_paper-2uav",
    eval_also="paper-4uav",
)


def _argv(values: dict) -> list[str]:
    """The command line of ``values``, written from the documented option syntax."""
    argv = []
    for k, v in values.items():
        opt = "--" + k.replace("_", "-")
        if k == "overrides":
            argv += ["--set", *(f"{a}={b}" for a, b in v.items())]
        elif isinstance(v, bool):
            argv.append(opt if v else "--no-" + opt[2:])
        elif isinstance(v, list):
            argv += [opt, *map(str, v)]
        elif isinstance(v, dict):
            argv += [opt, json.dumps(v)]
        else:
            argv += [opt, str(v)]
    return argv


def test_every_field_is_changed_by_the_round_trip_values():
    """The round trips below set every field away from its default (so none can pass unread)."""
    default = asdict(TrainConfig())
    assert set(CHANGED) == {f.name for f in fields(TrainConfig)}
    same = [k for k in CHANGED if default[k] == CHANGED[k]]
    assert same == []


def test_command_line_round_trip(tmp_path):
    values = {**CHANGED, "out": str(tmp_path / "fresh")}  # --resume of a folder with no config.json yet
    cfg = TrainConfig.from_args(_argv(values))
    assert asdict(cfg) == {**values, "features_extractor_kwargs": {"max_partners": 3, "hidden": 16}}


def test_resume_on_the_command_line_takes_the_saved_config_for_what_is_not_given(tmp_path):
    """``--out RUN --resume`` reads RUN/config.json for every option not on the command line
    (``--set`` included); a given option wins."""
    run = tmp_path / "run"
    saved = TrainConfig(**{**CHANGED, "out": str(run), "resume": False})
    saved.save(run / "config.json")
    cfg = TrainConfig.from_args(["--out", str(run), "--resume", "--total-timesteps", "9000"])
    want = {**asdict(saved), "resume": True, "total_timesteps": 9000}
    assert asdict(cfg) == want
    cfg = TrainConfig.from_args(["--out", str(run), "--resume", "--set", "p_detect=0.5"])
    assert cfg.overrides == {"p_detect": 0.5} and cfg.gamma == 0.95


def test_json_round_trip(tmp_path):
    cfg = TrainConfig(**CHANGED)
    cfg.save(tmp_path / "config.json")
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved == asdict(cfg)
    assert asdict(TrainConfig(**saved)) == asdict(cfg)


def test_no_arguments_give_the_defaults():
    assert asdict(TrainConfig.from_args([])) == asdict(TrainConfig())


@pytest.mark.parametrize(
    "argv,match",
    [
        (["--num-envs", "0"], "num_envs must be a positive integer, got 0"),
        (["--num-envs", "two"], "argument --num-envs: invalid int value: 'two'"),
        (["--set", "p_detec=0.5"], "p_detec"),
        (["--set", "p_detect"], "p_detect"),
        (["--features-extractor-kwargs", "{bad"], "argument --features-extractor-kwargs: invalid loads value"),
        (["--no-such-option", "1"], "unrecognized arguments: --no-such-option"),
    ],
)
def test_bad_command_lines_are_usage_errors(capsys, argv, match):
    with pytest.raises(SystemExit) as e:
        TrainConfig.from_args(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "usage: python -m training.train_ppo" in err and match in err


def test_help_lists_every_option_with_its_help_and_default(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "400")  # argparse wraps at the terminal's width, breaking at hyphens
    with pytest.raises(SystemExit) as e:
        TrainConfig.from_args(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    flat = " ".join(out.split())
    assert out.startswith("usage: python -m training.train_ppo")
    assert TrainConfig.DESCRIPTION in flat
    for f in fields(TrainConfig):
        if f.name == "overrides":
            continue
        opt = "--" + f.name.replace("_", "-")
        assert opt in out, opt
        assert " ".join(f.metadata["help"].split()) in flat, f.name
        if isinstance(f.default, bool):
            assert "--no-" + opt[2:] in out, opt
    assert "--set [KEY=VALUE ...]" in out and "--plugin" in out
    assert "(default: 100000)" in flat and "(default: runs/ppo)" in flat


# -- resume ------------------------------------------------------------------------------------
def test_check_resume_names_what_differs_and_lets_the_free_fields_change(tmp_path):
    path = tmp_path / "config.json"
    _cfg().check_resume(path)  # nothing saved yet: passes
    _cfg(num_envs=4).save(path)
    free = dict(resume=True, out="elsewhere", progress=False, total_timesteps=5, torch_threads=2, env_threads=2)
    free.update(eval_every=7, checkpoint_every=7, eval_also="paper-3uav")
    assert set(free) == set(TrainConfig.RESUME_FREE)
    _cfg(num_envs=4, **free).check_resume(path)
    with pytest.raises(ValueError) as e:
        _cfg(num_envs=8, gamma=0.9, net_arch=[32]).check_resume(path)
    msg = str(e.value)
    assert "different gamma, net_arch, num_envs" in msg  # in the fields' order
    assert "num_envs: saved 4, given 8" in msg and "add: --gamma 0.99 --net-arch 64 64 --num-envs 4" in msg
