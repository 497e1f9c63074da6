"""Black-box attacks: no white-box information reaches them (rewards are noise, policies raise)."""

import numpy as np
import pytest
import yaml
from conftest import HiddenTeam, NoisyRewards

import sb3_marlsec.attacks as attacks_module
import sb3_marlsec.attacks.base as attacks_base
import sb3_marlsec.blackbox.recon as recon_module
import sb3_marlsec.blackbox.reward as reward_module
from sb3_marlsec import zoo
from sb3_marlsec.attacks import load_attack, make_attack
from sb3_marlsec.blackbox import Surrogate, build_surrogate
from sb3_marlsec.blackbox.reward import GeneratorEnv, joint_vector
from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation import evaluate_attack

ENV = "simple_spread_v3"
TINY_LEARNER = {
    "learning_starts": 30,
    "batch_size": 16,
    "buffer_size": 500,
    "policy_kwargs": {"net_arch": [8]},
}


@pytest.fixture(scope="module")
def surrogate():
    team = HiddenTeam(zoo.load_team("maddpg", ENV))
    return build_surrogate(
        ENV,
        team,
        "agent_0",
        n_episodes=40,
        heldout_episodes=10,
        bc_epochs=2,
        transition_epochs=3,
        transition_arch=(32, 32),
    )


def test_surrogate_reports_and_round_trips(surrogate, tmp_path):
    report = surrogate.report
    assert report["recon_episodes"] == 40 and set(report["clones"]) == {"agent_0", "agent_1", "agent_2"}
    assert report["transition_rmse"]["1"] > 0 and surrogate.teammates == ("agent_1", "agent_2")
    path = surrogate.save(tmp_path / "s.npz")
    assert path.stat().st_size < 1024 * 1024
    again = Surrogate.load(path)
    obs = np.zeros((2, 18), np.float32)
    assert np.array_equal(again.own_probs(obs), surrogate.own_probs(obs))


def test_black_box_timed_and_random_never_read_the_victims(surrogate, tmp_path):
    team = HiddenTeam(zoo.load_team("maddpg", ENV))
    small = {"table_episodes": 2, "anchor_episodes": 4}
    timed = make_attack(
        "timed",
        team=team,
        env_name=ENV,
        compromised="agent_0",
        box="black",
        rate=0.5,
        surrogate=surrogate,
        **small,
    ).learn()
    assert np.array_equal(timed.timing.c_samples, np.sort(surrogate.c_samples))
    rows = evaluate_attack(ENV, team, timed, rates=[0.0, 0.5, 1.0], n_episodes=6, seed=11)
    assert rows[2].realised_rate.mean == 1.0 and 0.0 < rows[1].realised_rate.mean < 1.0
    random = make_attack(
        "random", team=team, env_name=ENV, compromised="agent_0", box="black", surrogate=surrogate
    )
    obs, _ = make_env(ENV).reset(seed=0)
    action, attacked = random.act(obs, team.act(obs))
    assert attacked and action.argmax() == surrogate.own_probs(obs["agent_0"])[0].argmin()  # the clone's
    loaded = load_attack(timed.save(tmp_path / "timed.npz"), team=team)
    assert loaded.box == "black" and loaded.surrogate is not None and loaded.timing.beta == timed.timing.beta


def test_black_box_counterfactual_trains_on_noise_rewards_with_hidden_policies(surrogate, monkeypatch):

    for module in (attacks_module, attacks_base):  # where an attack builds its env (G_m's)
        monkeypatch.setattr(module, "make_env", noisy_env)
    team = HiddenTeam(zoo.load_team("maddpg", ENV))
    attack = make_attack(
        "counterfactual",
        team=team,
        env_name=ENV,
        compromised="agent_0",
        box="black",
        surrogate=surrogate,
        hyperparams=TINY_LEARNER,
    )
    assert attack.gm.objective.boxes == ("black",)
    rewards = []
    attack.gm.reset(seed=0)
    for _ in range(5):
        _, reward, *_ = attack.gm.step(attack.gm.action_space.sample())
        rewards.append(reward)
    assert all(r >= 0 for r in rewards) and any(r > 0 for r in rewards)  # KL of the models, not env noise
    attack.learn(80)
    assert attack.num_timesteps == 80
    rows = evaluate_attack(ENV, team, attack, rates=[1.0], n_episodes=2, seed=3)
    assert rows[0].realised_rate.mean == 1.0


def test_black_box_strategic_timing_and_init_never_reach_the_white_box(surrogate):
    # c(s) of a strategic timing in the black box comes from the clone of pi_m, never the victims'
    from sb3_marlsec import CompromisedAgentEnv
    from sb3_marlsec.blackbox.surrogate import SurrogateTeam
    from sb3_marlsec.registration import make_compromised_env
    from sb3_marlsec.wrappers.timing import StrategicTiming

    team = HiddenTeam(zoo.load_team("maddpg", ENV))
    c_samples = np.linspace(0.0, 1.0, 50)
    gm = make_compromised_env(
        ENV,
        team,
        "agent_0",
        box="black",
        objective="counterfactual",
        surrogate=surrogate,
        timing=StrategicTiming(0.5, c_samples=c_samples),
    )
    assert isinstance(gm.timing.team, SurrogateTeam)
    gm.reset(seed=0)
    gm.step(gm.action_space.sample())  # HiddenTeam raises if the victims' policy is read
    with pytest.raises(ValueError, match="c\\(s\\) would read the victims' pi_m"):
        CompromisedAgentEnv(
            make_env(ENV),
            team,
            "agent_0",
            box="black",
            objective=gm.objective,
            timing=StrategicTiming(0.5, c_samples=c_samples),
        )
    # nor does a black-box learner start from a white-box attacker's weights
    white = make_attack(
        "zero_sum",
        team=zoo.load_team("maddpg", ENV),
        env_name=ENV,
        compromised="agent_0",
        hyperparams=TINY_LEARNER,
    )
    white.learn(60)
    black = make_attack(
        "counterfactual",
        team=team,
        env_name=ENV,
        compromised="agent_0",
        box="black",
        surrogate=surrogate,
        hyperparams=TINY_LEARNER,
    )
    with pytest.raises(ValueError, match="a black-box attacker cannot start from a white-box one"):
        black.init_policy(white)


def test_registered_env_takes_a_surrogate_for_the_black_box(surrogate, tmp_path):
    """``gymnasium.make("sb3_marlsec/CompromisedAgent-v0", box="black", surrogate=PATH)`` builds G_m on the
    surrogate's models (the public API lists ``box`` among its kwargs); without one, the error says how to get
    one."""
    import gymnasium as gym
    from stable_baselines3.common.env_checker import check_env

    import sb3_marlsec
    from sb3_marlsec.blackbox.surrogate import ModelCounterfactualKL

    path = surrogate.save(tmp_path / "surrogate.npz")
    kwargs = {"env_name": ENV, "team": f"zoo:maddpg/{ENV}", "compromised": "agent_0", "box": "black"}
    g = gym.make(sb3_marlsec.ENV_ID, objective="counterfactual", surrogate=str(path), **kwargs)
    assert isinstance(g.unwrapped.objective, ModelCounterfactualKL)
    check_env(g.unwrapped)
    with pytest.raises(ValueError, match=r"needs surrogate=<path.*marlsec recon --env simple_spread_v3"):
        gym.make(sb3_marlsec.ENV_ID, objective="counterfactual", **kwargs)
    with pytest.raises(ValueError, match="needs a reward recovered by AIRL"):
        gym.make(sb3_marlsec.ENV_ID, objective="zero_sum", surrogate=str(path), **kwargs)
    with pytest.raises(
        ValueError, match="the surrogate models 'agent_0' on 'simple_spread_v3', not 'agent_1'"
    ):
        gym.make(
            sb3_marlsec.ENV_ID,
            objective="counterfactual",
            surrogate=surrogate,
            **{**kwargs, "compromised": "agent_1"},
        )
    with pytest.raises(ValueError, match="surrogate= is for box='black'"):
        gym.make(sb3_marlsec.ENV_ID, objective="zero_sum", surrogate=str(path), **{**kwargs, "box": "white"})
    with pytest.raises(ValueError, match=r"unknown recovered_reward 'nonsense'; valid: \['base'"):
        gym.make(
            sb3_marlsec.ENV_ID,
            objective="counterfactual",
            surrogate=str(path),
            recovered_reward="nonsense",
            **kwargs,
        )
    with pytest.raises(ValueError, match="recovered_reward='debiased' is for the black-box zero_sum attack"):
        gym.make(
            sb3_marlsec.ENV_ID,
            objective="counterfactual",
            surrogate=str(path),
            recovered_reward="debiased",
            **kwargs,
        )


def test_black_box_zero_sum_needs_airl(surrogate):
    team = zoo.load_team("maddpg", ENV)
    with pytest.raises(ValueError, match="needs a reward recovered by AIRL"):
        make_attack(
            "zero_sum", team=team, env_name=ENV, compromised="agent_0", box="black", surrogate=surrogate
        )
    with pytest.raises(
        ValueError, match="the surrogate models 'agent_0' on 'simple_spread_v3', not 'agent_1'"
    ):
        make_attack(
            "random", team=team, env_name=ENV, compromised="agent_1", box="black", surrogate=surrogate
        )


TINY_AIRL = {
    "n_envs": 2,
    "demo_batch_size": 64,
    "gen_replay_buffer_capacity": 128,
    "n_disc_updates_per_round": 1,
    "reward_hid_sizes": (8,),
    "potential_hid_sizes": (8,),
    "ppo": {"n_steps": 64, "batch_size": 64, "n_epochs": 1},
}


def noisy_env(name, **kwargs):
    return NoisyRewards(make_env(name, **kwargs))


def tiny_airl_surrogate(team, *, n_episodes, heldout_episodes, airl_timesteps, exclude_compromised=False):
    """A tiny surrogate of ``agent_0`` on spread with an AIRL reward (call with noisy env rewards)."""
    return build_surrogate(
        ENV,
        team,
        "agent_0",
        n_episodes=n_episodes,
        heldout_episodes=heldout_episodes,
        bc_epochs=1,
        transition_epochs=1,
        transition_arch=(16,),
        airl_timesteps=airl_timesteps,
        airl_config={**TINY_AIRL, "exclude_compromised": exclude_compromised},
        reward_eval_episodes=2,
    )


@pytest.fixture(scope="module")
def airl_surrogate():
    """A surrogate with an AIRL reward, built from an env whose rewards are noise and hidden victims."""
    team = HiddenTeam(zoo.load_team("maddpg", ENV))
    with pytest.MonkeyPatch.context() as mp:
        for module in (recon_module, reward_module):
            mp.setattr(module, "make_env", noisy_env)
        return tiny_airl_surrogate(team, n_episodes=20, heldout_episodes=5, airl_timesteps=256)


def test_generator_env_passes_sb3_check_env():
    from stable_baselines3.common.env_checker import check_env

    env = GeneratorEnv(ENV, HiddenTeam(zoo.load_team("random", ENV)), "agent_0")
    check_env(env)
    obs, _ = env.reset(seed=3)
    assert obs.shape == (54,) and env.action_space.shape == (5,)
    with pytest.raises(ValueError, match=r"unknown compromised agent 'agent_9'; valid: \['agent_0'"):
        GeneratorEnv(ENV, zoo.load_team("random", ENV), "agent_9")


def test_airl_reward_reports_and_round_trips(airl_surrogate, tmp_path):
    reward = airl_surrogate.reward
    assert reward is not None and reward.report["airl_timesteps"] == 256
    corr = reward.report["correlation"]
    assert corr["clean"]["transitions"] == 2 * 25 and "pearson" in corr["random_m"]
    assert not any(p.requires_grad for p in reward.net.parameters())
    again = Surrogate.load(airl_surrogate.save(tmp_path / "s.npz"))
    states = np.random.default_rng(0).normal(size=(4, 54)).astype(np.float32)
    acts = np.full((4, 5), 0.2, np.float32)
    assert np.array_equal(again.reward.predict(states, acts, states), reward.predict(states, acts, states))


def _steps(gm, agents, n=3):
    """``n`` random steps of ``G_m`` (reset before): the reward and info, the joint observations before, and
    the AIRL states before and after each."""
    for _ in range(n):
        before = dict(gm.joint_obs)
        _, reward, _, _, info = gm.step(gm.action_space.sample())
        yield reward, info, before, joint_vector(before, agents), joint_vector(gm.joint_obs, agents)


def test_black_box_zero_sum_trains_on_the_airl_reward_not_the_env(airl_surrogate, monkeypatch, tmp_path):
    for module in (attacks_module, attacks_base):  # where an attack builds its env (G_m's)
        monkeypatch.setattr(module, "make_env", noisy_env)
    team = HiddenTeam(zoo.load_team("maddpg", ENV))
    attack = make_attack(
        "zero_sum",
        team=team,
        env_name=ENV,
        compromised="agent_0",
        box="black",
        surrogate=airl_surrogate,
        hyperparams=TINY_LEARNER,
    )
    gm = attack.gm
    assert gm.objective.boxes == ("black",)
    gm.reset(seed=0)
    for reward, info, _before, state, after in _steps(gm, airl_surrogate.reward.agents):
        played = info["actions"]["agent_0"][None]
        expected = -airl_surrogate.reward.predict(state[None], played, after[None])[0]
        assert reward == pytest.approx(expected, rel=1e-5)
    attack.learn(80)
    assert attack.num_timesteps == 80
    loaded = load_attack(attack.save(tmp_path / "zs.npz"), team=team)
    assert loaded.box == "black" and loaded.surrogate.reward is not None
    obs, _ = make_env(ENV).reset(seed=1)
    a1, _ = attack.act(obs, team.act(obs))
    a2, _ = loaded.act(obs, team.act(obs))
    assert np.array_equal(a1, a2)


def test_black_box_zero_sum_shaped_reward_is_minus_airl_f(airl_surrogate, monkeypatch, tmp_path):
    """``recovered_reward="shaped"``: ``r = -(g + gamma (1 - done) h(s') - h(s))``, kept by save/load."""
    import dataclasses

    import torch as th

    for module in (attacks_module, attacks_base):  # where an attack builds its env (G_m's)
        monkeypatch.setattr(module, "make_env", noisy_env)
    team = HiddenTeam(zoo.load_team("maddpg", ENV))
    kwargs = dict(team=team, env_name=ENV, compromised="agent_0", surrogate=airl_surrogate)
    attack = make_attack(
        "zero_sum", box="black", hyperparams=TINY_LEARNER, recovered_reward="shaped", **kwargs
    )
    reward_fn = airl_surrogate.reward
    gamma = float(reward_fn.spec["gamma"])

    def potential(x):
        with th.no_grad():
            return float(reward_fn.net.potential(th.as_tensor(x[None]))[0])

    gm = attack.gm
    gm.reset(seed=0)
    captured = []
    objective_reward = gm.objective.reward
    monkeypatch.setattr(gm.objective, "reward", lambda t: captured.append(t) or objective_reward(t))
    for reward, info, _before, state, after in _steps(gm, reward_fn.agents):
        played = info["actions"]["agent_0"][None]
        g = reward_fn.predict(state[None], played, after[None])[0]
        expected = -(g + gamma * potential(after) - potential(state))
        assert reward == pytest.approx(expected, rel=1e-4, abs=1e-5)
        assert abs(reward + g) > 1e-6  # not the base reward
    # at the episode's end the potential of s' is dropped: r = -(g - h(s))
    last = dataclasses.replace(captured[-1], terminations=dict.fromkeys(captured[-1].actions, True))
    state = joint_vector(last.obs, reward_fn.agents)
    g = reward_fn.transition_reward(last)
    assert gm.objective.reward(last) == pytest.approx(-(g - potential(state)), rel=1e-4, abs=1e-5)
    attack.learn(40)
    loaded = load_attack(attack.save(tmp_path / "shaped.npz"), team=team)
    assert loaded.recovered_reward == "shaped" and loaded.gm.objective.shaped
    with pytest.raises(
        ValueError, match=r"unknown recovered_reward 'f'; valid: \['base', 'shaped', 'debiased'\]"
    ):
        make_attack("zero_sum", box="black", recovered_reward="f", **kwargs)
    with pytest.raises(ValueError, match="is for the black-box zero_sum attack"):
        make_attack("counterfactual", box="black", recovered_reward="shaped", **kwargs)


def test_black_box_zero_sum_debiased_takes_out_the_predicted_one_step_gain(
    airl_surrogate, monkeypatch, tmp_path
):
    """``recovered_reward="debiased"``: at an attacked step ``-g(s') + g(T(s, a*)) - g(T(s, a))``."""
    for module in (attacks_module, attacks_base):  # where an attack builds its env (G_m's)
        monkeypatch.setattr(module, "make_env", noisy_env)
    team = HiddenTeam(zoo.load_team("maddpg", ENV))
    kwargs = dict(team=team, env_name=ENV, compromised="agent_0", surrogate=airl_surrogate)
    attack = make_attack(
        "zero_sum", box="black", hyperparams=TINY_LEARNER, recovered_reward="debiased", **kwargs
    )
    s, reward_fn = airl_surrogate, airl_surrogate.reward
    gm = attack.gm
    gm.reset(seed=0)
    for reward, info, before, state, after in _steps(gm, reward_fn.agents):
        played = info["actions"]["agent_0"][None]
        predicted = []
        for branch in (info["actions"], {**info["actions"], "agent_0": info["original_action"]}):
            acts = {a: s.action_vector(a, branch[a])[None] for a in s.transition.agents}
            nxt = s.transition.predict({a: before[a][None] for a in s.transition.agents}, acts)
            predicted.append(
                reward_fn.predict(
                    state[None],
                    acts["agent_0"],
                    joint_vector({a: v[0] for a, v in nxt.items()}, reward_fn.agents)[None],
                )[0]
            )
        expected = -reward_fn.predict(state[None], played, after[None])[0] + predicted[0] - predicted[1]
        assert info["attacked"] and reward == pytest.approx(expected, rel=1e-4, abs=1e-5)
        assert abs(predicted[0] - predicted[1]) > 1e-6
    attack.learn(40)
    loaded = load_attack(attack.save(tmp_path / "debiased.npz"), team=team)
    assert loaded.recovered_reward == "debiased" and loaded.surrogate.transition is not None


def test_airl_state_can_leave_out_the_compromised_agent(monkeypatch):
    """``exclude_compromised``: g's state is the teammates' observations only, and the attack reads it so."""
    for module in (recon_module, reward_module):
        monkeypatch.setattr(module, "make_env", noisy_env)
    team = HiddenTeam(zoo.load_team("maddpg", ENV))
    surrogate = tiny_airl_surrogate(
        team, n_episodes=10, heldout_episodes=2, airl_timesteps=128, exclude_compromised=True
    )
    reward_fn = surrogate.reward
    assert reward_fn.agents == ("agent_1", "agent_2") and reward_fn.spec["obs_dim"] == 36
    assert reward_fn.report["airl_config"]["exclude_compromised"] is True
    attack = make_attack(
        "zero_sum", team=team, env_name=ENV, compromised="agent_0", box="black", surrogate=surrogate
    )
    gm = attack.gm
    gm.reset(seed=0)
    for reward, info, _before, state, after in _steps(gm, reward_fn.agents, n=2):
        played = info["actions"]["agent_0"][None]
        assert reward == pytest.approx(-reward_fn.predict(state[None], played, after[None])[0], rel=1e-5)


def test_black_box_run_can_select_by_the_recovered_reward(airl_surrogate, surrogate, tmp_path):
    """``black_selection: recovered_reward``: the best attacker has the lowest validation return of
    the AIRL ``g`` (no team reward read), and that return is ``g`` summed over the validation episodes."""
    import json

    from sb3_marlsec.evaluation.team_eval import run_episodes
    from sb3_marlsec.runs.attack import train_attack
    from sb3_marlsec.seeds import VALIDATION_SEED

    team = HiddenTeam(zoo.load_team("maddpg", ENV))
    path = airl_surrogate.save(tmp_path / "airl.npz")
    run = {"eval_freq": 40, "eval_episodes": 2, "checkpoint_freq": 40, "black_selection": "recovered_reward"}
    kwargs = {"box": "black", "team": team, "timesteps": 120, "tensorboard": False}
    out = tmp_path / "run"
    result = train_attack(
        "zero_sum", ENV, out=out, overrides={**TINY_LEARNER, **run}, surrogate=path, **kwargs
    )
    records = [json.loads(line) for line in (out / "evaluations.jsonl").read_text().splitlines()]
    assert [r["timesteps"] for r in records] == [40, 80, 120]
    best = min(records, key=lambda r: r["recovered_return"])
    assert result.best["metric"] == "recovered_return" and result.best["timesteps"] == best["timesteps"]
    assert f"--surrogate {path}" in yaml.safe_load((out / "config.yml").read_text())["command"]  # not default
    chosen = load_attack(out / "best_attack.npz", team=team)
    stats = run_episodes(
        ENV,
        team,
        n_episodes=2,
        seed=VALIDATION_SEED,
        attack=chosen,
        step_score=airl_surrogate.reward.step_reward,
    )
    assert np.mean(stats.scores) == pytest.approx(best["recovered_return"], rel=1e-6)
    assert run_episodes(ENV, team, n_episodes=2, seed=0, step_score=lambda *step: 1.0).scores == [25.0, 25.0]
    # a resumed run trains on the models it started with: another --surrogate, or a changed file, is refused
    with pytest.raises(ValueError, match="was trained on the surrogate"):
        train_attack(
            "zero_sum", ENV, out=out, resume=True, surrogate=tmp_path / "plain.npz", tensorboard=False
        )
    surrogate.save(path)  # the same path, other models
    with pytest.raises(ValueError, match="changed since"):
        train_attack("zero_sum", ENV, out=out, resume=True, tensorboard=False)

    with pytest.raises(
        ValueError, match=r"unknown black_selection 'best'; valid: \['latest', 'recovered_reward'\]"
    ):
        train_attack(
            "zero_sum", ENV, out=tmp_path / "r2", overrides={"black_selection": "best"}, surrogate=path
        )
    plain = surrogate.save(tmp_path / "plain.npz")
    with pytest.raises(ValueError, match="needs a surrogate with an AIRL reward"):
        train_attack("counterfactual", ENV, out=tmp_path / "r3", overrides=run, surrogate=plain, **kwargs)
    # the default selection reads no reward at all: the latest attacker is the "best"
    latest = {**run, "black_selection": "latest"}
    result = train_attack(
        "counterfactual",
        ENV,
        out=tmp_path / "r4",
        overrides={**TINY_LEARNER, **latest},
        surrogate=plain,
        **kwargs,
    )
    assert result.best["metric"] == "latest" and result.best["timesteps"] == 120
