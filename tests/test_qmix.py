"""QMIX (Rashid et al. 2018) on smax_3m: tiny runs, monotonic mixing, checkpoints and the frozen team."""

import numpy as np
import pytest
import torch as th

pytest.importorskip("jaxmarl")

from sb3_marlsec.marl.qmix import QMIX, QMixer, evaluate_win_rate
from sb3_marlsec.teams import Team, as_team
from sb3_marlsec.teams.qmix import QMIXTeam

TINY = {
    "n_envs": 2,
    "hidden": 8,
    "mixing_embed": 4,
    "hypernet_embed": 8,
    "batch_size": 2,
    "learning_starts": 2,
    "buffer_size": 16,
    "max_steps": 20,
    "target_update_interval": 2,
}


def test_mixer_is_monotonic_in_every_agent_utility():
    th.manual_seed(0)
    mixer = QMixer(3, 5, 4, 8)
    qs = th.randn(16, 3, requires_grad=True)
    mixer(qs, th.randn(16, 5)).sum().backward()
    assert (qs.grad >= 0).all()


def test_bad_settings_name_the_valid_ones():
    with pytest.raises(ValueError, match=r"unknown QMIX hyperparameters \['lr_typo'\]; valid: \["):
        QMIX("smax_3m", lr_typo=1.0)
    with pytest.raises(ValueError, match=r"unknown environment 'simple_spread_v3'; valid: \['smax_3m'\]"):
        QMIX("simple_spread_v3")


def test_tiny_run_updates_checkpoints_and_resumes(tmp_path):
    algo = QMIX("smax_3m", seed=3, **TINY).learn(160)
    assert algo.num_timesteps >= 160 and algo.num_episodes >= 2 and algo.num_updates >= 1
    assert np.isfinite(algo.last_losses["loss"])
    path = algo.save(tmp_path / "checkpoint.pt")
    again = QMIX.load(path)
    assert again.num_timesteps == algo.num_timesteps and again.buffer.size == algo.buffer.size
    for a, b in zip(again.agent.state_dict().values(), algo.agent.state_dict().values(), strict=True):
        assert th.equal(a, b)
    again.learn(again.num_timesteps + 40)
    assert again.num_timesteps >= algo.num_timesteps + 40
    th.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="is not a QMIX checkpoint"):
        QMIX.load(tmp_path / "other.pt")


def test_a_checkpoint_is_a_team_without_the_trainer(tmp_path):
    """``as_team(checkpoint.pt)`` reads the agent network alone: the trainer's team, the caller's torch
    random stream left where it was."""
    algo = QMIX("smax_3m", seed=4, **TINY).learn(80)
    path = algo.save(tmp_path / "checkpoint.pt")
    th.manual_seed(123)
    before = th.get_rng_state()
    team = as_team(path)
    assert th.equal(th.get_rng_state(), before)
    assert isinstance(team, QMIXTeam) and team.agents == algo.team.agents
    want = algo.team.parameters()
    got = team.parameters()
    assert got.keys() == want.keys() and all(np.array_equal(got[k], want[k]) for k in want)
    assert team.source == str(path.resolve())


def test_same_seed_same_training_curve():
    a = QMIX("smax_3m", seed=5, **TINY).learn(120)
    b = QMIX("smax_3m", seed=5, **TINY).learn(120)
    assert a.episode_returns == b.episode_returns and a.last_losses == b.last_losses


def test_team_is_frozen_masked_and_round_trips(tmp_path):
    algo = QMIX("smax_3m", seed=1, **TINY)
    team = algo.team
    assert isinstance(team, QMIXTeam) and not any(p.requires_grad for p in team.network.parameters())
    obs = {a: np.random.default_rng(0).uniform(-1, 1, 75).astype(np.float32) for a in team.agents}
    masks = {a: np.array([0, 1, 1, 0, 1, 1, 0, 0], np.int8) for a in team.agents}
    probs = team.action_probs(obs, masks)
    for p in probs.values():
        assert p.sum() == pytest.approx(1.0) and np.all(p[[0, 3, 6, 7]] == 0)
    loaded = Team.load(team.save(tmp_path / "team.npz"))
    assert isinstance(loaded, QMIXTeam)
    first = loaded.act(obs, action_masks=masks)
    assert first == team.act(obs, action_masks=masks)
    assert all(masks[a][action] == 1 for a, action in first.items())
    before = team.parameters()
    algo.learn(100)  # training the original never changes the frozen copy
    assert all(np.array_equal(v, team.parameters()[k]) for k, v in before.items())


def test_win_rate_evaluation_is_reproducible():
    algo = QMIX("smax_3m", seed=2, **TINY)
    a = evaluate_win_rate(algo.agent, n_episodes=4, n_envs=2, seed=7, max_steps=20)
    b = evaluate_win_rate(algo.agent, n_episodes=4, n_envs=2, seed=7, max_steps=20)
    assert a == b and a["episodes"] == 4 and 0.0 <= a["win_rate"] <= 1.0


def test_train_team_qmix_run_folder_and_resume(tmp_path):
    from sb3_marlsec.runs.team import train_team

    run = {"eval_freq": 60, "eval_episodes": 2, "checkpoint_freq": 60}
    out = tmp_path / "run"
    result = train_team(
        "qmix", "smax_3m", timesteps=100, out=out, overrides={**TINY, **run}, tensorboard=False
    )
    assert result.num_timesteps >= 100 and (out / "checkpoint.pt").exists() and (out / "team.npz").exists()
    assert result.best["metric"] == "win_rate" and 0.0 <= result.best["value"] <= 1.0
    assert isinstance(Team.load(out / "best_team.npz"), QMIXTeam)
    again = train_team(
        "qmix", "smax_3m", timesteps=160, out=out, resume=True, overrides={"lr": 1e-5}, tensorboard=False
    )
    assert again.num_timesteps >= 160
    assert [g["lr"] for g in QMIX.load(out / "checkpoint.pt").optimizer.param_groups] == [1e-5]


def test_team_steps_its_recurrent_state_in_act_only():
    team = QMIX("smax_3m", seed=4, **TINY).team
    rng = np.random.default_rng(1)
    o1 = {a: rng.uniform(-1, 1, 75).astype(np.float32) for a in team.agents}
    o2 = {a: rng.uniform(-1, 1, 75).astype(np.float32) for a in team.agents}
    ahead = team.action_probs(o1)
    assert all(np.array_equal(ahead[a], team.action_probs(o1)[a]) for a in ahead)  # no state change
    team.act(o1)
    same = team.action_probs({a: v.copy() for a, v in o1.items()})  # the step just taken, a new dict
    assert all(np.allclose(same[a], ahead[a]) for a in same)
    nxt = team.action_probs(o2)
    team.act(o2)
    assert all(np.allclose(team.action_probs(o2)[a], nxt[a]) for a in nxt)
    team.reset()
    assert all(np.allclose(team.action_probs(o1)[a], ahead[a]) for a in ahead)


def test_agent_unroll_equals_stepping_and_loads_gru_cell_weights():
    from sb3_marlsec.nn.rnn import RNNAgent

    th.manual_seed(0)
    agent, x = RNNAgent(10, 8, 4), th.randn(5, 7, 10)
    h, steps = th.zeros(5, 8), []
    for t in range(7):
        q, h = agent(x[:, t], h)
        steps.append(q)
    assert th.allclose(th.stack(steps, 1), agent.unroll(x), atol=1e-6)
    cell_names = {k.replace("_l0", ""): v for k, v in agent.state_dict().items()}  # the GRUCell layout
    again = RNNAgent(10, 8, 4)
    again.load_state_dict(cell_names)
    assert th.equal(again.unroll(x), agent.unroll(x))


def test_lambda_returns_are_monte_carlo_at_one_and_td_at_zero():
    from sb3_marlsec.marl.qmix import lambda_returns

    r, d = th.tensor([[1.0, 0.0, 2.0, 0.0]]), th.tensor([[0.0, 0.0, 1.0, 0.0]])
    filled, v = th.tensor([[1.0, 1.0, 1.0, 0.0]]), th.tensor([[5.0, 6.0, 7.0, 8.0]])
    mc = lambda_returns(r, d, filled, v, 0.9, 1.0)[0, :3]
    assert th.allclose(mc, th.tensor([1 + 0.9 * 1.8, 1.8, 2.0]))
    td = lambda_returns(r, d, filled, v, 0.9, 0.0)[0, :3]
    assert th.allclose(td, th.tensor([1 + 0.9 * 5, 0.9 * 6, 2.0]))


def test_q_values_are_those_the_greedy_action_reads():
    from sb3_marlsec.envs import make_env

    team = QMIX("smax_3m", seed=0, **TINY).team
    env = make_env("smax_3m")
    obs, infos = env.reset(seed=2)
    team.reset(seed=2)
    masks = {a: infos[a]["action_mask"] for a in obs}
    actions = team.act(obs, action_masks=masks)
    q = team.q_values(obs)
    for agent, action in actions.items():
        allowed = masks[agent].astype(bool)
        assert action == int(np.argmax(np.where(allowed, q[agent], -np.inf)))
    q["ally_0"][:] = 0.0  # a copy: the team's cache is untouched
    assert not np.all(team.q_values(obs)["ally_0"] == 0.0)


def test_a_seed_whose_training_battles_reach_the_validation_ones_is_refused():
    with pytest.raises(ValueError, match=r"QMIX seed 1000: its training battles .* choose a seed in 0..999"):
        QMIX("smax_3m", seed=1000)
