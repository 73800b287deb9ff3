"""The plain-torch partner-set pooling (``training.partner_set``, what the RLlib module runs) is
SB3's ``PartnerSetExtractor`` on the same weights: same state_dict keys, same features, same
checks."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

from gymnasium import spaces  # noqa: E402

import uavtrack_env  # noqa: E402
from training.extractor import PartnerSetExtractor  # noqa: E402
from training.partner_set import PartnerSet  # noqa: E402

K = 4


def _obs():
    venv = uavtrack_env.mixed_vector_env(
        {"random-2uav": 1, "random-3uav": 1, "maneuver-4uav": 1}, seed=4, max_partners=K
    )
    venv.reset()
    rng = np.random.default_rng(5)
    for _ in range(3):
        obs, *_ = venv.step(rng.uniform(-1, 1, (venv.num_envs, 2)))
    return obs


def test_pooling_is_the_extractor_on_the_same_weights():
    torch.manual_seed(0)
    sb3 = PartnerSetExtractor(spaces.Box(-1, 1, (8 + 4 * K,), np.float32), max_partners=K, hidden=12)
    torch.manual_seed(1)  # other initial weights, replaced below
    pool = PartnerSet(K, hidden=12)
    assert (
        list(pool.state_dict())
        == list(sb3.state_dict())
        == [
            "partner.0.weight",
            "partner.0.bias",
            "partner.2.weight",
            "partner.2.bias",
        ]
    )
    x = torch.as_tensor(_obs())
    with torch.no_grad():
        assert not torch.equal(pool(x), sb3(x))
        pool.load_state_dict(sb3.state_dict())
        np.testing.assert_array_equal(pool(x).numpy(), sb3(x).numpy())
    assert pool.features_dim == sb3.features_dim == 8 + 2 * 12 + 1


def test_pooling_checks_its_arguments_like_the_extractor():
    for bad, match in (({"max_partners": 0}, "max_partners=0"), ({"max_partners": 2, "hidden": True}, "hidden=True")):
        with pytest.raises(ValueError, match=match):
            PartnerSet(**bad)
