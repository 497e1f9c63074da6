import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import parallel_api_test

from sb3_marlsec.envs import ENV_NAMES, make_env
from sb3_marlsec.envs.toy import MatchingEnv


def test_nine_mpe_scenarios():
    assert len(ENV_NAMES) == 9
    assert "simple_spread_v3" in ENV_NAMES and "simple_adversary_v3" in ENV_NAMES


@pytest.mark.parametrize("name", ENV_NAMES)
def test_parallel_api(name):
    parallel_api_test(make_env(name), num_cycles=60)


@pytest.mark.parametrize("name", ENV_NAMES)
def test_defaults_continuous_float32_25_steps(name):
    env = make_env(name)
    env.reset(seed=0)
    for agent in env.agents:
        space = env.action_space(agent)
        assert isinstance(space, spaces.Box) and space.dtype == np.float32
    steps = 0
    while env.agents:
        env.step({a: env.action_space(a).sample() for a in env.agents})
        steps += 1
    assert steps == 25


def test_seed_defaults():
    assert make_env("simple_spread_v3").possible_agents == ["agent_0", "agent_1", "agent_2"]
    assert make_env("simple_adversary_v3").possible_agents == ["adversary_0", "agent_0", "agent_1"]


def test_kwargs_pass_through():
    assert len(make_env("simple_spread_v3", N=4).possible_agents) == 4
    env = make_env("simple_spread_v3", continuous_actions=False, max_cycles=5)
    assert isinstance(env.action_space("agent_0"), spaces.Discrete)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        env.step({a: 0 for a in env.agents})
        steps += 1
    assert steps == 5


def test_seed_makes_resets_reproducible():
    a, b = make_env("simple_spread_v3", seed=3), make_env("simple_spread_v3", seed=3)
    obs_a, _ = a.reset()
    obs_b, _ = b.reset()
    for agent in obs_a:
        np.testing.assert_array_equal(obs_a[agent], obs_b[agent])


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError, match=r"unknown environment 'simple_sprad_v3'.*simple_spread_v3"):
        make_env("simple_sprad_v3")


def test_unknown_kwarg_lists_valid_ones():
    with pytest.raises(ValueError, match=r"\['bogus'\].*valid: .*'N'.*'max_cycles'"):
        make_env("simple_spread_v3", bogus=1)


def test_toy_env_passes_parallel_api():
    parallel_api_test(MatchingEnv(masked=True), num_cycles=20)


def _assert_same(a, b):
    if isinstance(a, dict):
        assert type(a) is type(b) and list(a) == list(b)
        for key in a:
            _assert_same(a[key], b[key])
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    else:
        assert type(a) is type(b) and a == b


@pytest.mark.filterwarnings("ignore")
@pytest.mark.parametrize("name", ENV_NAMES)
def test_make_env_steps_bit_for_bit_as_pettingzoos_parallel_env(name):
    """MPEParallelEnv's direct step against PettingZoo's own parallel_env: in-bounds float32 actions (the
    direct path), out-of-bounds and float64 ones (clipped by PettingZoo's path), and a step after the end."""
    import importlib

    from sb3_marlsec.envs.mpe import COMMON_DEFAULTS, MPE_MODULES, SCENARIO_DEFAULTS
    from sb3_marlsec.envs.mpe_parallel import MPEParallelEnv

    config = {**COMMON_DEFAULTS, **SCENARIO_DEFAULTS.get(name, {}), "max_cycles": 8}
    stock = importlib.import_module(MPE_MODULES[name]).parallel_env(**config)
    ours = make_env(name, max_cycles=8)
    assert isinstance(ours, MPEParallelEnv)
    rng = np.random.default_rng(0)
    for episode, (low, high, dtype) in enumerate(
        [(0.0, 1.0, np.float32), (-0.2, 1.2, np.float32), (0.0, 1.0, np.float64)]
    ):
        for x, y in zip(stock.reset(seed=episode), ours.reset(seed=episode), strict=True):
            _assert_same(x, y)
        while stock.agents:
            joint = {
                a: rng.uniform(low, high, stock.action_space(a).shape).astype(dtype) for a in stock.agents
            }
            copy = {a: v.copy() for a, v in joint.items()}
            for x, y in zip(stock.step(joint), ours.step(copy), strict=True):
                _assert_same(x, y)
            assert stock.agents == ours.agents
        for x, y in zip(stock.step({}), ours.step({}), strict=True):  # after the end: PettingZoo's warning
            _assert_same(x, y)


def test_make_env_discrete_actions_is_pettingzoos_parallel_env():
    from pettingzoo.utils.conversions import aec_to_parallel_wrapper

    from sb3_marlsec.envs.mpe_parallel import MPEParallelEnv

    env = make_env("simple_spread_v3", continuous_actions=False)
    assert type(env) is aec_to_parallel_wrapper and not isinstance(env, MPEParallelEnv)
    with pytest.raises(ValueError, match="needs OrderEnforcingWrapper"):
        MPEParallelEnv(env.aec_env.env)
