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
