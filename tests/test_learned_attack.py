import numpy as np
import pytest
from conftest import td3_team

from sb3_marlsec.attacks import LearnedAttack, load_attack, make_attack
from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation import evaluate_attack

ENV = "simple_spread_v3"
TINY = {"learning_starts": 50, "batch_size": 32, "policy_kwargs": {"net_arch": [16]}, "buffer_size": 2000}


@pytest.fixture
def team():
    return td3_team(make_env(ENV), seed=2)


def test_zero_sum_trains_acts_and_round_trips(team, tmp_path):
    before = team.parameters()
    attack = make_attack(
        "zero_sum", team=team, env_name=ENV, compromised="agent_0", rate=1.0, hyperparams=TINY
    )
    assert isinstance(attack, LearnedAttack)
    obs, _ = make_env(ENV).reset(seed=0)
    with pytest.raises(RuntimeError, match="not trained"):
        attack.act(obs)
    attack.learn(200)
    action, attacked = attack.act(obs)
    assert attacked and make_env(ENV).action_space("agent_0").contains(action)
    loaded = load_attack(attack.save(tmp_path / "zs.npz"), team=team)
    assert loaded.name == "zero_sum" and loaded.num_timesteps == attack.num_timesteps == 200
    env = make_env(ENV)
    obs, _ = env.reset(seed=1)
    for _ in range(10):
        a, b = attack.act(obs), loaded.act(obs)
        np.testing.assert_array_equal(a[0], b[0])
        obs, *_ = env.step({**team.act(obs), "agent_0": a[0]})
    for key, value in team.parameters().items():
        np.testing.assert_array_equal(value, before[key])


def test_learned_attack_bad_input(team):
    with pytest.raises(ValueError, match=r"unknown SB3 algorithm 'A3C'"):
        make_attack("zero_sum", team=team, env_name=ENV, compromised="agent_0", algo="A3C")
    attack = make_attack("zero_sum", team=team, env_name=ENV, compromised="agent_0")
    with pytest.raises(RuntimeError, match="nothing to save"):
        attack.save("never.npz")
    with pytest.raises(ValueError, match="total_timesteps must be >= 1"):
        attack.learn(0)


@pytest.mark.slow
def test_zero_sum_really_hurts_the_team():
    attack = make_attack(
        "zero_sum", team="zoo:random/simple_spread_v3", env_name=ENV, compromised="agent_0", rate=1.0
    )
    attack.learn(3000)
    clean, attacked = evaluate_attack(ENV, attack.team, attack, rates=[0.0, 1.0], n_episodes=100, seed=77)
    assert attacked.team_reward.high < clean.team_reward.low  # CIs apart: a real, measured drop
