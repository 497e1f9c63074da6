import numpy as np
import pytest

from sb3_marlsec.envs import ENV_NAMES, make_env
from sb3_marlsec.envs.state import restore, snapshot
from sb3_marlsec.envs.toy import MatchingEnv


def assert_same_step(a, b):
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for agent in x:
            np.testing.assert_array_equal(np.asarray(x[agent]), np.asarray(y[agent]))


@pytest.mark.parametrize("name", ENV_NAMES)
def test_restored_step_equals_the_real_step_bit_for_bit(name):
    env, twin = make_env(name), make_env(name)
    env.reset(seed=4)
    twin.reset(seed=4)
    rng = np.random.default_rng(0)
    while env.agents:
        actions = {a: rng.uniform(0, 1, env.action_space(a).shape).astype(np.float32) for a in env.agents}
        other = {a: rng.uniform(0, 1, env.action_space(a).shape).astype(np.float32) for a in env.agents}
        snap = snapshot(env)
        env.step(other)  # a counterfactual branch ...
        restore(env, snap)  # ... undone
        assert_same_step(env.step(actions), twin.step(actions))  # the same as never branching
    assert twin.agents == env.agents == []


def test_snapshot_needs_mpe():
    with pytest.raises(ValueError, match="PettingZoo MPE parallel env"):
        snapshot(MatchingEnv())
