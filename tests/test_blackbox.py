"""Black-box building blocks: reconnaissance, BC clones (imitation), the transition model."""

import numpy as np
import pytest

from sb3_marlsec import zoo
from sb3_marlsec.blackbox import Clone, Reconnaissance, clone_agent, collect, evaluate_clone
from sb3_marlsec.blackbox.transition import TransitionModel, evaluate_transition_model, fit_transition_model

ENV = "simple_spread_v3"


@pytest.fixture(scope="module")
def recon():
    return collect(ENV, zoo.load_team("maddpg", ENV), n_episodes=60, seed=123)


def test_collect_records_observations_and_joint_actions_only(recon, tmp_path):
    assert (
        recon.agents == ("agent_0", "agent_1", "agent_2") and recon.n_episodes == 60 and recon.horizon == 25
    )
    assert recon.obs["agent_0"].shape == (60, 26, 18) and recon.acts["agent_2"].shape == (60, 25, 5)
    again = collect(ENV, zoo.load_team("maddpg", ENV), n_episodes=2, seed=123)
    assert np.array_equal(again.obs["agent_1"], recon.obs["agent_1"][:2])
    path = recon.save(tmp_path / "recon.npz")
    loaded = Reconnaissance.load(path)
    assert all(np.array_equal(loaded.acts[a], recon.acts[a]) for a in recon.agents)
    assert not any(k for k in vars(loaded) if "reward" in k)
    train, held = recon.split(50)
    assert train.n_episodes == 50 and held.n_episodes == 10 and held.seed == 173
    with pytest.raises(ValueError, match="n_train must lie in 1..59"):
        recon.split(60)


def test_conditional_trajectories_append_the_compromised_action(recon):
    trajs = recon.trajectories("agent_1", condition_on="agent_0")
    assert len(trajs) == 60 and trajs[0].obs.shape == (26, 23) and trajs[0].acts.shape == (25, 5)
    assert np.array_equal(trajs[0].obs[:-1, 18:], recon.acts["agent_0"][0])
    assert np.all(trajs[0].obs[-1, 18:] == 0)


def test_bc_clone_fits_and_round_trips(recon):
    train, held = recon.split(50)
    clone = clone_agent(train, "agent_1", condition_on="agent_0", n_epochs=3, seed=0)
    inputs = held.inputs("agent_1", "agent_0").reshape(-1, 23)
    probs = clone.probs(inputs)
    assert probs.shape == (250, 5) and np.allclose(probs.sum(1), 1) and np.all(probs > 0)
    again = Clone.from_saved(clone.spec(), clone.arrays())
    assert np.array_equal(again.probs(inputs), probs)
    report = evaluate_clone(clone, held)
    assert 0.0 <= report.accuracy <= 1.0 and report.kl > 0 and report.samples == 250
    assert not any(p.requires_grad for p in clone.policy.parameters())


def test_transition_model_beats_standing_still_and_round_trips(recon, tmp_path):
    train, held = recon.split(50)
    model = fit_transition_model(train, n_epochs=15, net_arch=(64, 64), seed=0)
    report = evaluate_transition_model(model, held, horizons=(1, 5))
    assert report.rmse[1] < report.baseline_rmse[1] and report.rmse[5] < report.baseline_rmse[5]
    loaded = TransitionModel.load(model.save(tmp_path / "t.npz"))
    obs = {a: held.obs[a][:, 0] for a in held.agents}
    acts = {a: held.acts[a][:, 0] for a in held.agents}
    a, b = model.predict(obs, acts), loaded.predict(obs, acts)
    assert all(np.array_equal(a[k], b[k]) and a[k].shape == (10, 18) for k in held.agents)


def test_a_zero_continuous_action_is_still_an_action():
    # MPE's Box(0, 1) movement may be all zeros mid-episode: that step was acted, the trajectory keeps it
    from sb3_marlsec.blackbox.recon import Reconnaissance

    obs = {"a": np.ones((1, 4, 2), np.float32), "b": np.ones((1, 4, 2), np.float32)}
    acts = {"a": np.ones((1, 4, 5), np.float32), "b": np.ones((1, 4, 5), np.float32)}
    acts["a"][0, 1] = 0.0
    recon = Reconnaissance("simple_spread_v3", {}, ("a", "b"), obs, acts, 0, np.array([4]), False)
    assert recon.acted("a").tolist() == [[True, True, True, True]]
