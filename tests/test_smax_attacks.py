"""Attacks on smax_3m: action masks reach the team and every replacement action is an available one."""

import numpy as np
import pytest
import torch as th

pytest.importorskip("jaxmarl")

from sb3_marlsec.attacks import make_attack
from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation import evaluate_attack, evaluate_team
from sb3_marlsec.marl.qmix import QMIX
from sb3_marlsec.teams import RandomTeam
from sb3_marlsec.testing import check_team

ENV = "smax_3m"
TINY_LEARNER = {
    "learning_starts": 20,
    "batch_size": 8,
    "buffer_size": 200,
    "policy_kwargs": {"net_arch": [8]},
}
TINY = {"n_envs": 2, "hidden": 8, "mixing_embed": 4, "hypernet_embed": 8, "batch_size": 2, "max_steps": 100}


@pytest.fixture(scope="module")
def team():
    return QMIX(ENV, seed=0, **TINY).team


def test_teams_play_only_available_actions(team):
    env = make_env(ENV)  # raises on a masked-out action
    check_team(env, team, n_steps=40)
    check_team(env, RandomTeam.from_env(env, seed=0), n_steps=40)


def test_least_likely_replacement_is_available_and_rates_count_live_steps(team):
    attack = make_attack("random", team=team, env_name=ENV, compromised="ally_0", rate=1.0)
    env = make_env(ENV)
    obs, infos = env.reset(seed=5)
    team.reset(seed=5)
    masks = {a: infos[a]["action_mask"] for a in obs}
    action, attacked = attack.act(obs, team.act(obs, action_masks=masks), action_masks=masks)
    probs = team.action_probs(obs, masks)["ally_0"]
    available = np.flatnonzero(masks["ally_0"])
    assert attacked and action in available and probs[action] == probs[available].min()
    rows = evaluate_attack(ENV, team, attack, rates=[0.0, 0.5, 1.0], n_episodes=3, seed=11)
    assert rows[0].realised_rate.mean == 0.0 and rows[2].realised_rate.mean == 1.0
    assert set(rows[0].metrics) == {"win_rate"} and 0.0 <= rows[1].realised_rate.mean <= 1.0


def test_timed_attack_calibrates_on_smax(team):
    attack = make_attack(
        "timed",
        team=team,
        env_name=ENV,
        compromised="ally_1",
        rate=0.5,
        calibration_episodes=2,
        table_episodes=2,
        anchor_episodes=2,
    ).learn()
    rows = evaluate_attack(ENV, team, attack, rates=[0.5], n_episodes=2, seed=3)
    assert 0.0 <= rows[0].realised_rate.mean <= 1.0


def test_learned_attacker_trains_on_masked_logits(team):
    attack = make_attack(
        "zero_sum",
        team=team,
        env_name=ENV,
        compromised="ally_0",
        hyperparams=TINY_LEARNER,
    )
    attack.learn(60)
    assert attack.num_timesteps == 60
    rows = evaluate_attack(ENV, team, attack, rates=[1.0], n_episodes=2, seed=1)
    assert rows[0].realised_rate.mean == 1.0


def test_learned_timing_keeps_a_running_budget_on_battles(team):
    attack = make_attack(
        "zero_sum",
        team=team,
        env_name=ENV,
        compromised="ally_0",
        rate=0.25,
        timing="learned",
        hyperparams=TINY_LEARNER,
    )
    assert attack.timing.horizon is None and attack.gm.action_space.shape == (1 + 8,)  # gate + 8 logits
    attack.learn(40)
    attack.policy.actor.mu[-2].bias.data[0] = 100.0  # the gate always opens: only the budget limits it
    env = make_env(ENV)
    obs, infos = env.reset(seed=3)
    attack.reset(seed=3)
    attacked, alive = [], 0
    while env.agents:
        masks = {a: infos[a]["action_mask"] for a in obs if "action_mask" in infos.get(a, {})}
        actions = team.act(obs, action_masks=masks)
        if "ally_0" in obs:
            actions["ally_0"], hit = attack.act(obs, actions, action_masks=masks)
            assert masks["ally_0"][actions["ally_0"]]
            attacked.append(hit)
            alive += 1
        obs, _, _, _, infos = env.step(actions)
    assert sum(attacked) == alive // 4 and attacked[3] and not any(attacked[:3])  # slack 0: p * (t + 1)


def test_win_rate_is_the_headline_metric(team):
    result = evaluate_team(ENV, team, n_episodes=2, seed=0)
    assert set(result.metrics) == {"win_rate"} and result.metrics["win_rate"].mean in (0.0, 0.5, 1.0)


def test_snapshot_restore_replays_a_step_bit_for_bit():
    from sb3_marlsec.envs.state import restore, snapshot

    env = make_env(ENV)
    obs, infos = env.reset(seed=2)
    rng = np.random.default_rng(0)

    def random_actions(infos):
        return {a: int(rng.choice(np.flatnonzero(infos[a]["action_mask"]))) for a in env.agents}

    for _ in range(3):
        obs, _, _, _, infos = env.step(random_actions(infos))
    snap = snapshot(env)
    actions = random_actions(infos)
    first = env.step(actions)
    env.step(random_actions(first[4])) if env.agents else None
    restore(env, snap)
    again = env.step(actions)
    for a in first[0]:
        assert np.array_equal(first[0][a], again[0][a])
    assert first[1] == again[1] and first[2] == again[2]


def test_white_box_counterfactual_branches_smax_and_the_recurrent_team(team):
    attack = make_attack(
        "counterfactual",
        team=team,
        env_name=ENV,
        compromised="ally_0",
        hyperparams=TINY_LEARNER,
    )
    gm = attack.gm
    gm.reset(seed=4)
    before, snap = team.get_state(), gm.env.snapshot_state()
    gm.objective.before_step(gm, gm._team_actions, {**gm._team_actions, "ally_0": 0})  # both branches
    after = team.get_state()
    assert all(th.equal(x, y) for x, y in zip(before[:2], after[:2], strict=True))  # team state put back
    assert gm.env.snapshot_state()[1] is snap[1]  # env state put back
    rewards = []
    for _ in range(4):
        _, reward, terminated, truncated, _ = gm.step(gm.action_space.sample())
        rewards.append(reward)
        if terminated or truncated:
            break
    assert all(r >= 0 for r in rewards)
    attack.learn(40)
    assert attack.num_timesteps == 40


def test_validation_mid_battle_leaves_the_training_unchanged(team, tmp_path):
    """Validation plays battles with the training's own (recurrent) team in the middle of a training battle;
    the team's state is put back, so how many validation battles are played cannot change the attacker."""
    from sb3_marlsec.runs.attack import train_attack

    weights = []
    for episodes in (1, 3):
        overrides = {
            "gamma": 0.99,
            "budget_slack": 0.5,
            "timing": "learned",
            "n_steps": 64,
            "batch_size": 32,
            "policy_kwargs": {"net_arch": [8]},
            "eval_freq": 50,
            "eval_episodes": episodes,
        }
        out = tmp_path / f"eval{episodes}"
        train_attack(
            "zero_sum", ENV, team=team, rate=0.25, algo="PPO", timesteps=192, out=out,
            overrides=overrides, tensorboard=False,
        )  # fmt: skip
        weights.append(dict(np.load(out / "attack.npz")))
    assert weights[0].keys() == weights[1].keys()
    for key, value in weights[0].items():
        assert np.array_equal(value, weights[1][key]), key


def test_enjoy_replays_a_battle_in_which_units_die(team):
    from sb3_marlsec.enjoy import replay

    attack = make_attack("random", team=team, env_name=ENV, compromised="ally_0", rate=1.0)
    deaths = 0
    for seed in range(3):
        out = replay(attack, seed=seed)  # raised KeyError once an ally had died
        assert len(out.attacked) == len(out.team_reward) >= 1
        deaths += not all(out.attacked)  # steps after ally_0 died are not attacked
    assert deaths > 0  # the compromised ally died in at least one of the battles


def test_strategic_calibration_samples_c_with_masks_from_the_first_step_and_only_while_alive(team):
    from sb3_marlsec.wrappers.timing import StrategicTiming

    calls, acts, acting = [], [], []
    original_probs, original_act = team.action_probs, team.act

    def recording_probs(obs, action_masks=None, **kw):
        if not acting:  # the calibration's own calls (QMIX's act reads its probabilities too)
            calls.append((set(obs), action_masks, len(acts)))
        return original_probs(obs, action_masks=action_masks, **kw)

    def recording_act(obs, *args, **kw):
        acts.append(set(obs))
        acting.append(True)
        try:
            return original_act(obs, *args, **kw)
        finally:
            acting.pop()

    team.action_probs, team.act = recording_probs, recording_act
    try:
        timing = StrategicTiming(0.5)
        timing.calibrate(make_env(ENV), team, "ally_0", n_episodes=3, seed=0)
    finally:
        del team.action_probs, team.act
    assert calls and len(calls) == timing.c_samples.size
    for agents, masks, n_acts in calls:
        assert agents == {"ally_0"} and masks is not None and "ally_0" in masks  # the step-0 masks too
        assert n_acts >= 1 and "ally_0" in acts[n_acts - 1]  # after the team acted, ally_0 alive
