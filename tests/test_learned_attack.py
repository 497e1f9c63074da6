import numpy as np
import pytest
from conftest import td3_team

from sb3_marlsec.attacks import LearnedAttack, load_attack, make_attack
from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation import evaluate_attack
from sb3_marlsec.evaluation.team_eval import run_episodes
from sb3_marlsec.serialization import load_artifact, save_artifact
from sb3_marlsec.wrappers.compromised import CompromisedAgentEnv
from sb3_marlsec.wrappers.timing import LearnedTiming, make_timing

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


def test_learned_timing_budget_and_features():
    timing = LearnedTiming(0.25, horizon=25, rounding="round")
    timing.reset(np.random.default_rng(0))
    assert timing.budget == 6
    offered = []
    for _ in range(25):
        offered.append(timing.should_attack({}, {}))
        if offered[-1]:
            np.testing.assert_allclose(timing.features()[1], (6 - timing.attacked) / 6)
            assert timing.decide(1.0) and not timing.forced
    assert offered == [True] * 6 + [False] * 19  # the episode's budget, then nothing
    timing.reset(np.random.default_rng(0))
    declined = []
    for _ in range(25):  # a gate that never opens: the budget is spent on the last 6 steps anyway
        assert timing.should_attack({}, {})
        declined.append(timing.decide(-1.0))
    assert declined == [False] * 19 + [True] * 6
    running = LearnedTiming(0.25, slack=0.0)  # no fixed length: attacked + 1 <= p (t + 1), never forced
    running.reset(np.random.default_rng(0))
    pattern = []
    for _ in range(8):
        offered_now = running.should_attack({}, {})
        pattern.append(offered_now and running.decide(1.0))
    assert pattern == [False, False, False, True] * 2
    running.reset(np.random.default_rng(0))
    assert not any(running.should_attack({}, {}) and running.decide(-1.0) for _ in range(40))
    with pytest.raises(ValueError, match="horizon must be"):
        LearnedTiming(0.5, horizon=0)
    with pytest.raises(ValueError, match="slack must be"):
        LearnedTiming(0.5, slack=-1.0)
    with pytest.raises(ValueError, match=r"unknown timing 'sometimes'; valid: \['bernoulli', 'learned'"):
        make_timing("sometimes", 0.5)
    with pytest.raises(ValueError, match=r"unknown budget rounding 'up'; valid: \['expected', 'round'\]"):
        LearnedTiming(0.5, horizon=25, rounding="up")


def test_learned_timing_expected_budget_spends_the_nominal_rate_on_average():
    rng = np.random.default_rng(3)
    timing = LearnedTiming(0.25, horizon=25)  # p * 25 = 6.25: 6 or 7 steps, 7 in a quarter of episodes
    budgets = []
    for _ in range(4000):
        timing.reset(rng)
        budgets.append(timing.budget)
        spent = sum(timing.should_attack({}, {}) and timing.decide(-1.0) for _ in range(25))
        assert spent == timing.budget  # forced at the end: the episode's whole budget, never more
    assert set(budgets) == {6, 7}
    assert abs(np.mean(budgets) / 25 - 0.25) < 0.003  # realised rate 0.25 in expectation (0.24 rounded)
    again = LearnedTiming(0.25, horizon=25)
    again.reset(np.random.default_rng(3))
    first = LearnedTiming(0.25, horizon=25)
    first.reset(np.random.default_rng(3))
    assert again.budget == first.budget  # drawn from the timing's generator: reproducible per seed
    whole = LearnedTiming(0.4, horizon=25)  # p * 25 = 10: no draw, the generator is untouched
    rng = np.random.default_rng(5)
    whole.reset(rng)
    assert whole.budget == 10 and rng.random() == np.random.default_rng(5).random()


@pytest.mark.parametrize("gate", [1.0, -1.0])
def test_gm_with_learned_timing_gates_within_the_budget(team, gate):
    gm = CompromisedAgentEnv(make_env(ENV), team, "agent_0", timing="learned", attack_rate=0.25)
    base = make_env(ENV)
    assert gm.action_space.shape == (1 + base.action_space("agent_0").shape[0],)
    assert gm.observation_space.shape == (base.observation_space("agent_0").shape[0] + 2,)
    obs, _ = gm.reset(seed=4)
    assert gm.observation_space.contains(obs)
    action = np.full(gm.action_space.shape, -1.0, np.float32)
    action[0] = gate
    decisions, attacked, steps, done = 0, 0, 0, False
    while not done:
        obs, _, term, trunc, info = gm.step(action)
        decisions, attacked, steps = decisions + 1, attacked + info["attacked"], steps + info["env_steps"]
        done = term or trunc
    assert steps == 25
    budget = gm.timing.budget
    assert budget in (6, 7)  # 6.25 steps on average: 6 or 7 in an episode
    if gate > 0:  # attacks until the budget is spent; the rest of the episode plays out inside one step
        assert (decisions, attacked, info["realised_attack_rate"]) == (budget, budget, budget / 25)
    else:  # never opens: every step is offered, and the budget is spent on the last ones whatever the gate
        assert (decisions, attacked, info["realised_attack_rate"]) == (25, budget, budget / 25)


def test_learned_timing_attack_trains_round_trips_and_keeps_its_budget(team, tmp_path):
    before = team.parameters()
    attack = make_attack(
        "zero_sum",
        team=team,
        env_name=ENV,
        compromised="agent_0",
        rate=0.25,
        algo="PPO",
        timing="learned",
        hyperparams={"n_steps": 64, "batch_size": 32, "n_epochs": 1, "policy_kwargs": {"net_arch": [16]}},
    )
    attack.learn(128)
    loaded = load_attack(attack.save(tmp_path / "gated.npz"), team=team)
    assert isinstance(loaded.timing, LearnedTiming) and loaded.timing.rounding == "expected"
    first, second = (run_episodes(ENV, team, n_episodes=8, seed=9, attack=a) for a in (attack, loaded))
    assert first.attacked_fraction == second.attacked_fraction
    assert first.team_reward == second.team_reward
    assert set(first.attacked_fraction) == {0.24, 0.28}  # 6 or 7 of the 25 steps, 6.25 on average
    meta, arrays = load_artifact(tmp_path / "gated.npz")  # as saved before budget_rounding existed
    del meta["budget_rounding"]
    old_loaded = load_attack(save_artifact(tmp_path / "rounded.npz", meta, arrays), team=team)
    assert old_loaded.timing.rounding == "round"  # those attackers were trained and measured with it
    rounded = run_episodes(ENV, team, n_episodes=4, seed=9, attack=old_loaded)
    assert rounded.attacked_fraction == [0.24] * 4  # exactly round(p * 25) of the 25 steps
    with pytest.raises(ValueError, match=r"unknown timing 'often' for a learned attack; valid"):
        make_attack("zero_sum", team=team, env_name=ENV, compromised="agent_0", timing="often")
    for key, value in team.parameters().items():
        np.testing.assert_array_equal(value, before[key])


def test_an_attack_trained_with_another_sb3_class_is_refused_on_load_not_rebuilt_as_ddpg(team, tmp_path):
    from stable_baselines3 import DDPG

    class MyDDPG(DDPG):
        pass

    attack = make_attack(
        "zero_sum", team=team, env_name=ENV, compromised="agent_0", algo=MyDDPG, hyperparams=TINY
    )
    attack.learn(200)
    attack.save(tmp_path / "mine.npz")
    with pytest.raises(ValueError, match=r"SB3 algorithm 'MyDDPG', which loading can rebuild only for \["):
        load_attack(tmp_path / "mine.npz", team=team)
