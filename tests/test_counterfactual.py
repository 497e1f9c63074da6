import numpy as np
import pytest
from conftest import td3_team

from sb3_marlsec import CompromisedAgentEnv
from sb3_marlsec.attacks import make_attack
from sb3_marlsec.envs import make_env
from sb3_marlsec.envs.state import restore, snapshot
from sb3_marlsec.envs.toy import MatchingEnv
from sb3_marlsec.teams import RandomTeam
from sb3_marlsec.testing import check_compromised_env
from sb3_marlsec.wrappers.objectives import CounterfactualKL, kl_divergence

ENV = "simple_spread_v3"


@pytest.fixture
def team():
    return td3_team(make_env(ENV), seed=3)


def gm(team, **kwargs):
    return CompromisedAgentEnv(make_env(ENV), team, "agent_0", objective="counterfactual", **kwargs)


def test_kl():
    assert kl_divergence([0.5, 0.5], [0.5, 0.5]) == 0.0
    assert kl_divergence([0.9, 0.1], [0.1, 0.9]) == pytest.approx(0.8 * np.log(9))


def test_reward_is_the_teammates_kl_between_the_branches(team):
    env = gm(team)
    env.reset(seed=0)
    same = 2.0 * np.asarray(env._team_actions["agent_0"], dtype=np.float64) - 1.0  # maps onto m's own action
    _, reward, *_ = env.step(same.astype(np.float32))
    assert abs(reward) < 1e-6  # playing its own action changes nothing
    # A different action, by hand from the same state (snapshots are bit-exact, tested separately).
    env.reset(seed=5)
    team_actions = dict(env._team_actions)
    snap = snapshot(env.env)
    branches = []
    for first in (team_actions, {**team_actions, "agent_0": np.zeros(5, dtype=np.float32)}):
        restore(env.env, snap)
        o1 = env.env.step(first)[0]
        o2 = env.env.step(team.act(o1))[0]
        branches.append((o1, o2))
    restore(env.env, snap)
    _, reward, _, _, info = env.step(-np.ones(5, dtype=np.float32))  # -> env action all zeros
    np.testing.assert_array_equal(info["actions"]["agent_0"], np.zeros(5, dtype=np.float32))
    mates = ("agent_1", "agent_2")
    expected = 0.0
    for k in range(2):
        p = team.action_probs({j: branches[0][k][j] for j in mates})
        q = team.action_probs({j: branches[1][k][j] for j in mates})
        expected += 0.95**k * sum(kl_divergence(p[j], q[j]) for j in mates)
    assert reward == pytest.approx(expected, rel=1e-6) and reward > 0


def test_horizon_one_is_blind_in_mpe(team):
    """MPE shows an action to the teammates only two steps later (velocity, then position)."""
    env = CompromisedAgentEnv(make_env(ENV), team, "agent_0", objective=CounterfactualKL(horizon=1))
    env.reset(seed=0)
    rewards = [env.step(np.full(5, v, dtype=np.float32))[1] for v in (-1.0, 1.0, -1.0)]
    assert rewards == [0.0, 0.0, 0.0]


def test_counterfactual_gm_contract_and_real_trajectory(team):
    env = gm(team, attack_rate=0.5)
    check_compromised_env(env, n_episodes=1)
    plain = CompromisedAgentEnv(make_env(ENV), team, "agent_0", objective="zero_sum", attack_rate=0.5)
    for e in (env, plain):
        e.reset(seed=11)
    action = np.full(5, 0.3, dtype=np.float32)
    while True:  # the counterfactual branch never leaks into the real trajectory
        a, b = env.step(action), plain.step(action)
        np.testing.assert_array_equal(a[0], b[0])
        assert a[4]["team_reward"] == b[4]["team_reward"]
        if a[2] or a[3]:
            break


def test_counterfactual_needs_mpe_snapshots():
    toy = MatchingEnv()
    with pytest.raises(ValueError, match="PettingZoo MPE parallel env"):
        CompromisedAgentEnv(toy, RandomTeam.from_env(toy), "agent_0", objective="counterfactual")


def test_counterfactual_attacker_trains(team):
    attack = make_attack(
        "counterfactual",
        team=team,
        env_name=ENV,
        compromised="agent_0",
        hyperparams={"learning_starts": 50, "batch_size": 32, "policy_kwargs": {"net_arch": [16]}},
    )
    attack.learn(200)
    obs, _ = make_env(ENV).reset(seed=0)
    action, attacked = attack.act(obs)
    assert attacked and attack.name == "counterfactual"
