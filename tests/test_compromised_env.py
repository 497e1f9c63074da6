import functools

import gymnasium as gym
import numpy as np
import pytest
from conftest import td3_team
from gymnasium import spaces
from stable_baselines3 import DDPG, PPO, TD3
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import sb3_marlsec
from sb3_marlsec import CompromisedAgentEnv
from sb3_marlsec.envs import ENV_NAMES, make_env
from sb3_marlsec.envs.toy import MatchingEnv
from sb3_marlsec.evaluation import evaluate_on_gm
from sb3_marlsec.teams import CallableTeam, RandomTeam
from sb3_marlsec.testing import check_compromised_env

MULTI_AGENT = [n for n in ENV_NAMES if n != "simple_v3"]
SCENARIO_AGENTS = [(n, a) for n in MULTI_AGENT for a in make_env(n).possible_agents]


def gm(env_name="simple_spread_v3", compromised="agent_0", team=None, **kwargs):
    env = make_env(env_name)
    return CompromisedAgentEnv(env, team or RandomTeam.from_env(env, seed=0), compromised, **kwargs)


def episode(env, seed=0, action=None):
    obs, info = env.reset(seed=seed)
    steps = []
    while True:
        a = env.action_space.sample() if action is None else action
        obs, reward, terminated, truncated, info = env.step(a)
        steps.append((reward, info))
        if terminated or truncated:
            return steps, info


@pytest.mark.parametrize(("env_name", "agent"), SCENARIO_AGENTS)
def test_check_env_every_scenario_and_agent(env_name, agent):
    env = gm(env_name, agent, attack_rate=0.5)
    check_env(env)
    check_compromised_env(env, n_episodes=1)


def test_discrete_mpe_actions_are_logits():
    env = make_env("simple_spread_v3", continuous_actions=False)
    g = CompromisedAgentEnv(env, RandomTeam.from_env(env, seed=0), "agent_1")
    assert g.action_space == spaces.Box(-1, 1, (5,), np.float32)
    check_compromised_env(g)
    g.reset(seed=0)
    _, _, _, _, info = g.step(np.array([0, 0, 0, 0.5, 0], dtype=np.float32))
    assert info["actions"]["agent_1"] == 3


def test_action_mask_is_respected():
    env = MatchingEnv(n_agents=2, n_actions=3, masked=True)
    g = CompromisedAgentEnv(env, RandomTeam.from_env(env, seed=0), "agent_0")
    check_compromised_env(g)
    g.reset(seed=0)
    _, _, _, _, info = g.step(np.array([-1, 0, 1], dtype=np.float32))  # prefers the masked action 2
    assert info["actions"]["agent_0"] == 1


@pytest.mark.parametrize("algo", [PPO, TD3, DDPG])
def test_sb3_learns_on_gm(algo, spread_team):
    env = gm(team=spread_team, attack_rate=0.5)
    before = spread_team.parameters()
    kwargs = {"n_steps": 64, "batch_size": 32} if algo is PPO else {"learning_starts": 50, "batch_size": 32}
    model = algo("MlpPolicy", env, policy_kwargs={"net_arch": [16]}, seed=0, **kwargs).learn(300)
    assert model.num_timesteps >= 300
    for key, value in spread_team.parameters().items():
        np.testing.assert_array_equal(value, before[key])


def test_full_rate_attacks_every_step_with_the_mapped_action():
    env = gm()
    steps, last = episode(env, action=np.ones(5, dtype=np.float32))
    assert len(steps) == 25 and last["realised_attack_rate"] == 1.0
    for reward, info in steps:
        assert info["attacked"] and info["env_steps"] == 1
        np.testing.assert_array_equal(info["actions"]["agent_0"], np.ones(5, dtype=np.float32))
        assert reward == pytest.approx(-info["team_reward"])  # zero-sum objective
    _, _, _, _, info = (env.reset(seed=0), *env.step(-np.ones(5, dtype=np.float32)))[1:]
    np.testing.assert_array_equal(info["actions"]["agent_0"], np.zeros(5, dtype=np.float32))


def test_zero_rate_is_the_clean_team():
    env = gm(attack_rate=0.0)
    steps, last = episode(env, action=np.ones(5, dtype=np.float32))
    assert len(steps) == 25 and last["realised_attack_rate"] == 0.0
    for _, info in steps:
        assert not info["attacked"]
        np.testing.assert_array_equal(info["actions"]["agent_0"], info["original_action"])


def test_evaluate_on_gm_counts_every_env_step_at_low_rates():
    # reset plays the steps before the first attacked one, and whole episodes without one: their team
    # reward is in reset's info, and evaluate_on_gm counts it (and those episodes, at realised rate 0)
    env = make_env("simple_spread_v3")
    played = []  # [team return, ended] of every env episode, read off the env itself
    step = env.step

    def recording_step(actions):
        out = step(actions)
        if not played or played[-1][1]:
            played.append([0.0, False])
        played[-1][0] += sum(float(out[1][a]) for a in env.possible_agents)
        played[-1][1] = not env.agents
        return out

    env.step = recording_step
    g = CompromisedAgentEnv(env, RandomTeam.from_env(env, seed=0), "agent_0", attack_rate=0.02)
    result = evaluate_on_gm(g, lambda obs: g.action_space.sample(), n_episodes=6, seed=0)
    assert result.episodes == len(played) > 6 and all(ended for _, ended in played)
    assert result.team_return.mean == pytest.approx(np.mean([r for r, _ in played]))
    assert result.realised_rate.mean < 0.045  # attacked-only episodes alone would read about 0.06


def test_partial_rate_is_a_semi_mdp():
    env = gm(attack_rate=0.3)
    rates, covered = [], []
    for seed in range(60):
        obs, reset_info = env.reset(seed=seed)
        total = reset_info["skipped_steps"]
        while True:
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            assert info["attacked"]  # the attacker only sees the steps it controls
            assert reward == pytest.approx(-info["team_reward"])  # summed over the covered steps
            total += info["env_steps"]
            if terminated or truncated:
                break
        covered.append(total)
        rates.append(info["realised_attack_rate"])
    assert covered == [25] * 60
    assert abs(np.mean(rates) - 0.3) < 0.05


def test_team_reward_is_the_cooperating_side():
    env = gm("simple_adversary_v3", "agent_0")
    assert env.team_agents == ("agent_0", "agent_1")
    env.reset(seed=0)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert info["team_reward"] == pytest.approx(info["rewards"]["agent_0"] + info["rewards"]["agent_1"])


def test_compromised_agent_dropping_out_plays_the_episode_out():
    env = MatchingEnv(n_agents=3, max_steps=6, drop_out_at=2)
    g = CompromisedAgentEnv(env, RandomTeam.from_env(env, seed=0), "agent_0")
    g.reset(seed=0)
    _, _, term1, trunc1, info1 = g.step(g.action_space.sample())
    assert not (term1 or trunc1) and info1["env_steps"] == 1
    _, reward, terminated, truncated, info = g.step(g.action_space.sample())
    assert info["env_steps"] == 5 and (terminated or truncated)  # steps 2..6 folded into this one
    assert reward == pytest.approx(-info["team_reward"])


def test_seeding_reproduces_and_differs(spread_team):
    env = gm(team=spread_team, attack_rate=0.5)
    a, _ = episode(env, seed=3, action=np.zeros(5, dtype=np.float32))
    b, _ = episode(env, seed=3, action=np.zeros(5, dtype=np.float32))
    c, _ = episode(env, seed=4, action=np.zeros(5, dtype=np.float32))
    assert [r for r, _ in a] == [r for r, _ in b]
    assert [r for r, _ in a] != [r for r, _ in c]


def test_aec_env_is_converted():
    from pettingzoo.mpe import simple_spread_v3

    aec = simple_spread_v3.env(continuous_actions=True)
    env = CompromisedAgentEnv(aec, RandomTeam.from_env(make_env("simple_spread_v3"), seed=0), "agent_2")
    check_compromised_env(env, n_episodes=1)


def make_gm_for_vec(seed: int):
    return gm(attack_rate=0.5)


@pytest.mark.parametrize("vec_cls", [DummyVecEnv, SubprocVecEnv])
def test_vec_envs(vec_cls):
    venv = vec_cls([functools.partial(make_gm_for_vec, i) for i in range(2)])
    venv.seed(0)
    venv.reset()
    for _ in range(30):
        _, rewards, dones, infos = venv.step(np.stack([venv.action_space.sample() for _ in range(2)]))
        assert len(infos) == 2 and all("team_reward" in i for i in infos)
    venv.close()


def test_gymnasium_make_with_saved_team_and_zoo_id(tmp_path):
    env = make_env("simple_spread_v3")
    path = RandomTeam.from_env(env, seed=0).save(tmp_path / "team.npz")
    g = gym.make(
        sb3_marlsec.ENV_ID,
        env_name="simple_spread_v3",
        team=str(path),
        compromised="agent_1",
        attack_rate=0.5,
    )
    g.reset(seed=0)
    g.step(g.action_space.sample())
    check_env(g.unwrapped)
    g = gym.make(
        "sb3_marlsec/CompromisedAgent-v0",
        env_name="simple_adversary_v3",
        team="zoo:random/simple_adversary_v3",
        compromised="agent_0",
        objective="zero_sum",
        box="white",
    )
    assert isinstance(g.unwrapped, CompromisedAgentEnv)


def test_attack_rate_is_settable():
    env = gm(attack_rate=0.5)
    env.attack_rate = 0.25
    assert env.attack_rate == 0.25 and env.timing.rate == 0.25
    with pytest.raises(ValueError, match="got 2"):
        env.attack_rate = 2


# -- bad input ------------------------------------------------------------------------------------


def test_unknown_compromised_agent():
    with pytest.raises(ValueError, match=r"unknown compromised agent 'agent_9'; valid: \['agent_0'"):
        gm(compromised="agent_9")


def test_team_lacking_an_agent():
    env = make_env("simple_spread_v3")
    small = make_env("simple_spread_v3", N=2)
    with pytest.raises(ValueError, match=r"lacks agent\(s\) \['agent_2'\]"):
        CompromisedAgentEnv(env, RandomTeam.from_env(small), "agent_0")


def test_team_with_mismatched_spaces():
    env = make_env("simple_spread_v3")
    wrong_obs = make_env("simple_spread_v3", N=4)  # 4 agents: bigger observations
    team = td3_team(wrong_obs)
    with pytest.raises(ValueError, match="fit 'simple_spread_v3': its observation space of 'agent_0'"):
        CompromisedAgentEnv(env, team, "agent_0")
    discrete = make_env("simple_spread_v3", continuous_actions=False)
    with pytest.raises(ValueError, match="its action space of 'agent_0' is Discrete"):
        CompromisedAgentEnv(env, RandomTeam.from_env(discrete), "agent_0")


@pytest.mark.parametrize("rate", [-0.1, 1.5, float("nan"), "0.5", True, None])
def test_bad_rates(rate):
    with pytest.raises(ValueError, match="attack rate must"):
        gm(attack_rate=rate)


def test_unknown_objective_box_timing():
    with pytest.raises(
        ValueError, match=r"unknown objective 'zerosum'; valid: \['counterfactual', 'zero_sum'\]"
    ):
        gm(objective="zerosum")
    with pytest.raises(ValueError, match=r"unknown box 'grey'; valid: \['white', 'black'\]"):
        gm(box="grey")
    with pytest.raises(ValueError, match=r"objective 'zero_sum' supports boxes \['white'\]"):
        gm(box="black")  # the black box may not read the env's rewards
    with pytest.raises(
        ValueError, match=r"unknown timing 'sometimes'; valid: \['bernoulli', 'learned', 'timed'\]"
    ):
        gm(timing="sometimes")


def test_single_agent_env_is_refused():
    env = make_env("simple_v3")
    with pytest.raises(ValueError, match=r"multi-agent env.*'simple_v3' has agents \['agent_0'\]"):
        CompromisedAgentEnv(env, RandomTeam.from_env(env), "agent_0")


def test_step_before_reset():
    with pytest.raises(RuntimeError, match="reset"):
        gm().step(np.zeros(5, dtype=np.float32))


def test_callable_team_without_env_spaces_is_normalised():
    env = make_env("simple_spread_v3")
    still = np.array([1, 0, 0, 0, 0], dtype=np.float32)
    g = CompromisedAgentEnv(env, lambda obs: dict.fromkeys(obs, still), "agent_0")
    assert isinstance(g.team, CallableTeam)
    check_compromised_env(g, n_episodes=1)


def test_to_env_action_is_the_clipped_affine_map_bit_for_bit():
    """``low + (clip(a, -1, 1) + 1) * (high - low) / 2`` in float64, cast to the agent's dtype: the Python
    float path gives NumPy's bits, infinities and signed zeros included; a NaN is refused."""
    env = make_env("simple_spread_v3")
    gm = CompromisedAgentEnv(make_env("simple_spread_v3"), RandomTeam.from_env(env, seed=0), "agent_0")
    space = env.action_space("agent_0")
    low = space.low.astype(np.float64)
    half = (space.high.astype(np.float64) - low) / 2.0
    rng = np.random.default_rng(0)
    for k in range(2000):
        action = (rng.standard_normal(5) * rng.choice([1e-8, 0.1, 1.0, 3.0, 1e6])).astype(np.float32)
        if k % 5 == 0:
            action[rng.integers(5)] = rng.choice([-1.0, 1.0, -0.0, 0.0, np.nan, np.inf, -np.inf])
        with np.errstate(over="ignore"):  # float16 overflows to inf, as intended
            inputs = [action, action.astype(np.float64), action.astype(np.float16), action.tolist()]
        if k % 50 == 0:  # other dtypes go through float64
            ints = np.clip(np.nan_to_num(action, posinf=9.0, neginf=-9.0), -9.0, 9.0).astype(np.int64)
            inputs += [ints, action > 0, np.float64(2.0) * action]
        for given in inputs:
            as64 = np.asarray(given).astype(np.float64)
            if np.isnan(as64).any():  # refused, not sent to the env (PettingZoo's guard is an assert)
                with pytest.raises(ValueError, match="holds NaN; not sent to the env"):
                    gm.to_env_action(given)
                continue
            expected = (low + (np.clip(as64, -1.0, 1.0) + 1.0) * half).astype(space.dtype)
            got = gm.to_env_action(given)
            assert got.dtype == expected.dtype and got.shape == expected.shape
            assert got.tobytes() == expected.tobytes()


def test_checks_hold_under_python_dash_o(tmp_path):
    """Under ``python -O`` (asserts stripped) a NaN attacker action is still refused before the env, and the
    contract checks of ``sb3_marlsec.testing`` still fail a broken team."""
    import subprocess
    import sys

    code = """
import numpy as np
from sb3_marlsec import CompromisedAgentEnv, zoo
from sb3_marlsec.envs import make_env
from sb3_marlsec.teams import CallableTeam
from sb3_marlsec.testing import check_team

env = make_env("simple_spread_v3")
gm = CompromisedAgentEnv(env, zoo.load_team("random", "simple_spread_v3"), "agent_0")
gm.reset(seed=0)
try:
    gm.step(np.full(5, np.nan, dtype=np.float32))
except ValueError as err:
    print("refused:", err)
spaces = {a: env.action_space(a) for a in env.possible_agents}
broken = CallableTeam(lambda obs: {a: np.full(5, 7.0, np.float32) for a in obs}, action_spaces=spaces,
                      observation_spaces={a: env.observation_space(a) for a in env.possible_agents})
try:
    check_team(env, broken, n_steps=2)
except AssertionError as err:
    print("check failed:", err)
"""
    out = subprocess.run(
        [sys.executable, "-O", "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert "refused: the attacker's action [nan, nan, nan, nan, nan] holds NaN" in out
    assert "check failed: action" in out and "is outside Box" in out
