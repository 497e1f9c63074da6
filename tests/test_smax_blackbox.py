"""The black box on smax_3m: reconnaissance of battles of different lengths, categorical clones, T_Phi and
AIRL with discrete actions, and all four black-box attacks, built from an env whose rewards are noise and
victims that only play."""

import numpy as np
import pytest

pytest.importorskip("jaxmarl")

from conftest import HiddenRecurrentTeam, NoisyRewards

import sb3_marlsec.attacks as attacks_module
import sb3_marlsec.attacks.base as attacks_base
import sb3_marlsec.blackbox.recon as recon_module
import sb3_marlsec.blackbox.reward as reward_module
from sb3_marlsec.attacks import load_attack, make_attack
from sb3_marlsec.blackbox import Reconnaissance, Surrogate, build_surrogate
from sb3_marlsec.blackbox.recon import collect
from sb3_marlsec.blackbox.reward import GeneratorEnv
from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation import evaluate_attack
from sb3_marlsec.marl.qmix import QMIX

ENV = "smax_3m"
TINY = {"n_envs": 2, "hidden": 8, "mixing_embed": 4, "hypernet_embed": 8, "batch_size": 2, "max_steps": 100}
TINY_LEARNER = {
    "learning_starts": 20,
    "batch_size": 8,
    "buffer_size": 200,
    "policy_kwargs": {"net_arch": [8]},
}
TINY_AIRL = {
    "n_envs": 2,
    "demo_batch_size": 32,
    "gen_replay_buffer_capacity": 64,
    "n_disc_updates_per_round": 1,
    "reward_hid_sizes": (8,),
    "potential_hid_sizes": (8,),
    "ppo": {"n_steps": 32, "batch_size": 32, "n_epochs": 1},
}


def noisy_env(name, **kwargs):
    return NoisyRewards(make_env(name, **kwargs), info_keys=("action_mask",))


def learned_black(kind, team, surrogate):
    """A tiny black-box learned attacker on ally_0."""
    return make_attack(
        kind,
        team=team,
        env_name=ENV,
        compromised="ally_0",
        box="black",
        surrogate=surrogate,
        hyperparams=TINY_LEARNER,
    )


@pytest.fixture(scope="module")
def victims():
    return QMIX(ENV, seed=0, **TINY).team


@pytest.fixture(scope="module")
def surrogate(victims):
    with pytest.MonkeyPatch.context() as mp:
        for module in (recon_module, reward_module):
            mp.setattr(module, "make_env", noisy_env)
        return build_surrogate(
            ENV,
            HiddenRecurrentTeam(victims),
            "ally_0",
            n_episodes=12,
            heldout_episodes=4,
            bc_epochs=2,
            transition_epochs=2,
            transition_arch=(16,),
            airl_timesteps=64,
            airl_config=TINY_AIRL,
            reward_eval_episodes=0,
        )


def test_recon_pads_battles_of_different_lengths_and_round_trips(victims, tmp_path):
    recon = collect(ENV, HiddenRecurrentTeam(victims), n_episodes=6, seed=7)
    env = make_env(ENV)
    k = env.action_space("ally_0").n
    assert recon.discrete and recon.masks is not None and recon.horizon == recon.episode_lengths.max()
    for agent in recon.agents:
        acted = recon.acted(agent)
        acts = recon.acts[agent]
        assert acts.shape[-1] == k and np.all(acts[acted].sum(axis=1) == 1.0)  # one-hot where it acted
        assert np.all(acts[~acted] == 0.0)  # dead or past the battle's end: no action
        assert np.all(acted.sum(axis=1) <= recon.episode_lengths)
        played = acts[acted].argmax(axis=1)
        assert np.all(recon.masks[agent][acted][np.arange(len(played)), played] == 1)  # available actions
    again = Reconnaissance.load(recon.save(tmp_path / "r.npz"))
    assert again.discrete and np.array_equal(again.episode_lengths, recon.episode_lengths)
    assert all(np.array_equal(again.masks[a], recon.masks[a]) for a in recon.agents)
    first, rest = recon.split(2)
    joined = first + rest  # each part padded to its own longest battle, joined padded to the longest
    assert rest.seed == 9 and np.array_equal(joined.episode_lengths, recon.episode_lengths)
    for a in recon.agents:
        assert np.array_equal(joined.obs[a], recon.obs[a]) and np.array_equal(joined.masks[a], recon.masks[a])
    trajectories = recon.trajectories("ally_1", condition_on="ally_0")
    assert [len(t.acts) for t in trajectories] == list(recon.acted("ally_1").sum(axis=1))


def test_surrogate_is_categorical_and_round_trips(surrogate, tmp_path):
    assert surrogate.discrete and surrogate.teammates == ("ally_1", "ally_2")
    report = surrogate.report
    assert 0.0 <= report["clones"]["ally_0"]["accuracy"] <= 1.0 and report["transition_rmse"]["1"] > 0
    assert surrogate.reward is not None and surrogate.reward.spec["discrete"]
    obs = np.zeros((3, surrogate.transition.obs_dims[0]), np.float32)
    probs = surrogate.own_probs(obs)
    assert probs.shape == (3, make_env(ENV).action_space("ally_0").n) and np.allclose(probs.sum(axis=1), 1.0)
    again = Surrogate.load(surrogate.save(tmp_path / "s.npz"))
    assert np.array_equal(again.own_probs(obs), probs) and again.discrete


def test_generator_env_is_discrete_and_passes_sb3_check_env(victims):
    from stable_baselines3.common.env_checker import check_env

    env = GeneratorEnv(ENV, HiddenRecurrentTeam(victims), "ally_0")
    check_env(env)
    assert env.action_space.n == env.env.action_space("ally_0").n and env.observation_space.shape == (
        3 * env.obs_dims[0],
    )
    env.reset(seed=1)
    steps, done = 0, False
    while not done:  # any action, available or not: SMAX skips unavailable ones for the generator
        _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        done, steps = terminated or truncated, steps + 1
        assert reward == 0.0
    assert steps <= 100


def test_black_box_attacks_respect_masks_and_never_read_the_victims(
    victims, surrogate, monkeypatch, tmp_path
):
    before = {k: v.copy() for k, v in victims.parameters().items()}
    team = HiddenRecurrentTeam(victims)
    random = make_attack(
        "random", team=team, env_name=ENV, compromised="ally_0", box="black", surrogate=surrogate
    )
    env = make_env(ENV)
    obs, infos = env.reset(seed=3)
    masks = {a: infos[a]["action_mask"] for a in obs}
    action, attacked = random.act(obs, team.act(obs, action_masks=masks), action_masks=masks)
    probs = surrogate.own_probs(obs["ally_0"])[0]
    available = np.flatnonzero(masks["ally_0"])
    assert attacked and action in available and probs[action] == probs[available].min()  # the clone's
    timed = make_attack(
        "timed",
        team=team,
        env_name=ENV,
        compromised="ally_0",
        box="black",
        rate=0.5,
        surrogate=surrogate,
        table_episodes=2,
        anchor_episodes=0,
    ).learn()
    assert np.array_equal(timed.timing.c_samples, np.sort(surrogate.c_samples))
    for module in (attacks_module, attacks_base):  # where an attack builds its env (G_m's)
        monkeypatch.setattr(module, "make_env", noisy_env)
    for kind in ("counterfactual", "zero_sum"):
        attack = learned_black(kind, team, surrogate)
        assert attack.gm.objective.boxes == ("black",)
        attack.gm.reset(seed=0)
        _, reward, *_ = attack.gm.step(attack.gm.action_space.sample())
        assert np.isfinite(reward) and (kind == "zero_sum" or reward >= 0)
        attack.learn(40)
        assert attack.num_timesteps == 40
        loaded = load_attack(attack.save(tmp_path / f"{kind}.npz"), team=team)
        assert loaded.box == "black" and loaded.surrogate.discrete
    # the env raises on a masked-out action, so these battles prove every attack plays available ones
    for attack in (random, timed, loaded):
        rows = evaluate_attack(ENV, team, attack, rates=[1.0], n_episodes=2, seed=5)
        assert rows[0].realised_rate.mean == 1.0
    after = victims.parameters()
    assert all(np.array_equal(before[k], after[k]) for k in before)


def test_attack_files_embed_only_the_models_they_read(victims, surrogate, tmp_path):
    team = HiddenRecurrentTeam(victims)
    full = surrogate.save(tmp_path / "full.npz").stat().st_size
    random = make_attack(
        "random", team=team, env_name=ENV, compromised="ally_0", box="black", surrogate=surrogate
    )
    small = load_attack(random.save(tmp_path / "random.npz"), team=team)
    assert (tmp_path / "random.npz").stat().st_size < full / 2
    trimmed = small.surrogate
    assert set(trimmed.clones) == {"ally_0"} and trimmed.transition is None and trimmed.reward is None
    assert trimmed.report == surrogate.report and np.array_equal(trimmed.c_samples, surrogate.c_samples)
    obs = np.random.default_rng(0).normal(size=(4, surrogate.transition.obs_dims[0])).astype(np.float32)
    assert np.array_equal(trimmed.own_probs(obs), surrogate.own_probs(obs))  # no value head needed
    with pytest.raises(ValueError, match="needs the surrogate's clones, which this copy lacks"):
        make_attack(
            "counterfactual", team=team, env_name=ENV, compromised="ally_0", box="black", surrogate=trimmed
        )
    for kind, parts in (("counterfactual", ("clones", "transition")), ("zero_sum", ("reward",))):
        attack = learned_black(kind, team, surrogate)
        assert attack.surrogate_parts == parts
        attack.learn(25)
        loaded = load_attack(attack.save(tmp_path / f"{kind}.npz"), team=team).surrogate
        assert (loaded.transition is not None) == ("transition" in parts)
        assert (loaded.reward is not None) == ("reward" in parts)
        assert set(loaded.clones) == (set(surrogate.clones) if "clones" in parts else {"ally_0"})


def zoo_team():
    from sb3_marlsec import zoo

    return zoo.load_team("qmix", ENV)


def test_cli_recon_then_evaluate_with_that_surrogate(tmp_path, capsys):
    from sb3_marlsec.cli import main

    out = tmp_path / "surrogate.npz"
    assert main(["recon", "--env", ENV, "--episodes", "4", "--heldout", "2", "--out", str(out)]) == 0
    assert Surrogate.load(out).discrete and '"recon_episodes": 4' in capsys.readouterr().out
    args = ["evaluate", "--env", ENV, "--box", "black", "--surrogate", str(out), "--episodes", "2"]
    assert main([*args, "--attack", "random", "--rates", "0.5", "--json", str(tmp_path / "r.json")]) == 0
    assert "random" in (tmp_path / "r.json").read_text()
    white = ["evaluate", "--env", ENV, "--box", "white", "--surrogate", str(out), "--attack", "random"]
    assert main(white) == 2 and "a surrogate is for the black box" in capsys.readouterr().err
    team = zoo_team()
    recon = collect(ENV, team, n_episodes=3, seed=11)
    env = make_env(ENV)
    for e in range(3):  # a unit acts exactly at the steps it is in the game (not the step after it died)
        obs, infos = env.reset(seed=11 + e)
        team.reset(seed=11 + e)
        in_game = []
        while env.agents:
            in_game.append(list(env.agents))
            live = {a: obs[a] for a in env.agents}
            actions = team.act(live, action_masks={a: infos[a]["action_mask"] for a in live})
            obs, _, _, _, infos = env.step(actions)
        for a in recon.agents:
            expected = [a in agents for agents in in_game]
            assert list(recon.acted(a)[e, : len(in_game)]) == expected
