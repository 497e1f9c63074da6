import shutil

import numpy as np
import pytest
from conftest import td3_team
from gymnasium import spaces

from sb3_marlsec import CompromisedAgentEnv, zoo
from sb3_marlsec.attacks import load_attack, make_attack
from sb3_marlsec.attacks.replacement import least_likely, uniform
from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation import evaluate_attack, evaluate_team
from sb3_marlsec.teams import CallableTeam
from sb3_marlsec.testing import check_compromised_env
from sb3_marlsec.wrappers.timing import StrategicTiming, c_value

ENV = "simple_spread_v3"
FAST = {
    "calibration_episodes": 20,
    "table_episodes": 5,
    "anchor_episodes": 0,
}  # tiny calibration for unit tests


@pytest.fixture
def team():
    return td3_team(make_env(ENV), seed=1)


def test_least_likely_action():
    box = spaces.Box(0, 1, (5,), np.float32)
    np.testing.assert_array_equal(least_likely(np.array([0.3, 0.1, 0.2, 0.05, 0.35]), box), [0, 0, 0, 1, 0])
    assert least_likely(np.array([0.5, 0.2, 0.3]), spaces.Discrete(3)) == 1
    assert least_likely(np.array([0.5, 0.2, 0.3]), spaces.Discrete(3), mask=np.array([1, 0, 1])) == 2
    assert box.contains(uniform(box, np.random.default_rng(0)))
    assert c_value(np.array([0.1, 0.6, 0.3])) == pytest.approx(0.5)


def jittery_team():
    """A team whose policy changes quickly from step to step (so c(s) does too), for rate statistics."""
    env = make_env(ENV)
    weights = np.random.default_rng(0).normal(size=(5, 18))

    def probs(o):
        z = weights @ np.sin(50.0 * o)
        e = np.exp(z - z.max())
        return (e / e.sum()).astype(np.float32)

    return CallableTeam(
        dict.fromkeys(env.possible_agents, probs),
        action_spaces={a: env.action_space(a) for a in env.possible_agents},
        probs=dict.fromkeys(env.possible_agents, lambda o: probs(o).astype(np.float64)),
    )


@pytest.mark.parametrize("name", ["random", "timed"])
def test_realised_rate_matches_nominal(name):
    team = jittery_team()
    kwargs = {"calibration_episodes": 20, "table_episodes": 15, "anchor_episodes": 40}
    attack = make_attack(name, team=team, env_name=ENV, compromised="agent_0", rate=0.5, **kwargs).learn()
    rows = evaluate_attack(ENV, team, attack, rates=[0.0, 0.25, 0.5, 0.75, 1.0], n_episodes=40, seed=123)
    for row in rows:
        assert abs(row.realised_rate.mean - row.rate) <= 0.05, (row.rate, row.realised_rate)
    assert rows[0].drop == 0.0 and attack.rate == 0.5  # the rate is restored


def test_attack_hurts_and_victims_stay_frozen(team):
    before = team.parameters()
    attack = make_attack("timed", team=team, env_name=ENV, compromised="agent_1", rate=1.0, **FAST).learn()
    clean = evaluate_team(ENV, team, n_episodes=20, seed=5)
    rows = evaluate_attack(ENV, team, attack, rates=[0.0, 1.0], n_episodes=20, seed=5)
    assert rows[0].team_reward.mean == pytest.approx(clean.team_reward.mean)  # rate 0 is the clean team
    assert rows[1].team_reward.mean != rows[0].team_reward.mean
    for key, value in team.parameters().items():
        np.testing.assert_array_equal(value, before[key])
    with pytest.raises(ValueError, match="rates is empty"):
        evaluate_attack(ENV, team, attack, rates=[], n_episodes=2)


def test_attacked_action_is_the_least_likely_one(team):
    attack = make_attack("random", team=team, env_name=ENV, compromised="agent_2", rate=1.0)
    obs, _ = make_env(ENV).reset(seed=0)
    action, attacked = attack.act(obs)
    probs = team.action_probs(obs)["agent_2"]
    assert attacked and np.argmax(action) == np.argmin(probs) and action.sum() == 1.0
    attack.rate = 0.0
    action, attacked = attack.act(obs)
    assert not attacked
    np.testing.assert_array_equal(action, team.act(obs)["agent_2"])


def test_timed_threshold_is_calibrated(team):
    attack = make_attack(
        "timed",
        team=team,
        env_name=ENV,
        compromised="agent_0",
        rate=0.25,
        calibration_episodes=10,
        table_episodes=4,
        anchor_episodes=0,
    )
    with pytest.raises(RuntimeError, match="not calibrated"):
        _ = attack.timing.beta
    attack.timing.calibrate(make_env(ENV), team, "agent_0", n_episodes=10, seed=0)
    samples = attack.timing.c_samples
    assert samples.size == 10 * 25
    assert attack.timing.beta == pytest.approx(np.quantile(samples, 0.75))  # clean quantile before the table
    attack.learn()
    betas, realised = attack.timing.rate_table
    assert np.all(np.diff(betas) > 0) and np.all(np.diff(realised) <= 0)
    attack.rate = 0.5
    assert attack.timing.beta == pytest.approx(np.interp(0.5, realised[::-1], betas[::-1]))


def test_save_load_round_trip(team, tmp_path):
    team_file = team.save(tmp_path / "team.npz")
    attack = make_attack("timed", team=str(team_file), env_name=ENV, compromised="agent_0", rate=0.5, **FAST)
    attack.learn()
    path = attack.save(tmp_path / "timed.npz")
    loaded = load_attack(path)  # finds its team through the saved reference
    assert loaded.name == "timed" and loaded.rate == 0.5 and loaded.timing.beta == attack.timing.beta
    env = make_env(ENV)
    obs, _ = env.reset(seed=3)
    for _ in range(10):
        a, b = attack.act(obs), loaded.act(obs)
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1] == b[1]
        obs, *_ = env.step({**attack.team.act(obs), "agent_0": a[0]})
    anonymous = make_attack("random", team=team, env_name=ENV, compromised="agent_0").save(tmp_path / "r.npz")
    with pytest.raises(ValueError, match="pass team="):
        load_attack(anonymous)
    assert load_attack(anonymous, team=team).name == "random"
    with pytest.raises(ValueError, match="not a saved attack"):
        load_attack(team_file)


def test_zoo_load_attack_dispatches(team, tmp_path, monkeypatch):
    root = tmp_path / "zoo"
    shutil.copytree(zoo.zoo_root(), root)
    monkeypatch.setenv(zoo.ZOO_ENV_VAR, str(root))
    folder = root / "random-white" / ENV
    path = make_attack(
        "random", team="zoo:random/simple_spread_v3", env_name=ENV, compromised="agent_0", rate=0.25
    ).save(folder / "attack.npz")
    (folder / "README.md").write_text("# card\n")
    zoo.add_entry(kind="attack", algo="random", env=ENV, box="white", file=path, card=folder / "README.md")
    loaded = zoo.load_attack("random", ENV, box="white")
    assert loaded.rate == 0.25 and loaded.compromised == "agent_0"


def test_strategic_timing_in_gm(team):
    timing = StrategicTiming(0.5)
    timing.calibrate(make_env(ENV), team, "agent_0", n_episodes=10, seed=99)
    env = CompromisedAgentEnv(make_env(ENV), team, "agent_0", timing=timing, attack_rate=0.5)
    check_compromised_env(env, n_episodes=2)


def test_bad_attack_input(team):
    with pytest.raises(
        ValueError,
        match=r"unknown attack 'sneaky'; valid: \['random', 'timed', 'counterfactual', 'zero_sum'\]",
    ):
        make_attack("sneaky", team=team, env_name=ENV, compromised="agent_0")
    with pytest.raises(
        ValueError, match=r"unknown replacement 'worst'; valid: \['least_likely', 'uniform'\]"
    ):
        make_attack("random", team=team, env_name=ENV, compromised="agent_0", replacement="worst")
    with pytest.raises(ValueError, match=r"unknown compromised agent 'agent_5'"):
        make_attack("random", team=team, env_name=ENV, compromised="agent_5")
    with pytest.raises(ValueError, match="attack rate must be in"):
        make_attack("timed", team=team, env_name=ENV, compromised="agent_0", rate=1.5)
    with pytest.raises(ValueError, match=r"unknown box 'grey'; valid: \['white', 'black'\]"):
        make_attack("random", team=team, env_name=ENV, compromised="agent_0", box="grey")
    with pytest.raises(ValueError, match=r"box='black' needs surrogate="):
        make_attack("random", team=team, env_name=ENV, compromised="agent_0", box="black")


def test_rate_table_fit_is_monotone_and_unbiased():
    from sb3_marlsec.wrappers.timing import _isotonic_decreasing

    rng = np.random.default_rng(0)
    noisy = np.clip(np.linspace(1, 0, 41) + rng.normal(0, 0.05, 41), 0, 1)
    fit = _isotonic_decreasing(noisy)
    assert np.all(np.diff(fit) <= 1e-12) and fit.mean() == pytest.approx(noisy.mean())
    already = np.linspace(1, 0, 9)
    assert np.array_equal(_isotonic_decreasing(already), already)
    # a running minimum sits below the truth; the isotonic fit does not
    assert np.mean(np.minimum.accumulate(noisy) - np.linspace(1, 0, 41)) < np.mean(
        fit - np.linspace(1, 0, 41)
    )


def test_strategic_calibration_warns_when_c_ties_at_the_threshold():
    import warnings

    from sb3_marlsec.teams import RandomTeam
    from sb3_marlsec.wrappers.timing import StrategicTiming

    env = make_env("simple_spread_v3")
    timing = StrategicTiming(0.5)
    with pytest.warns(UserWarning, match=r"100% of the clean c samples equal the threshold 0.*rate is 0.000"):
        timing.calibrate(env, RandomTeam.from_env(env, seed=0), "agent_0", n_episodes=2, seed=0)
    spread = StrategicTiming(0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a team whose confidence varies: no warning
        spread.set_c_samples(np.linspace(0.0, 1.0, 101))
    empty = StrategicTiming(0.5)
    empty.set_c_samples(np.array([]))  # nothing sampled: no tie check; reading beta says what is missing
    with pytest.raises(RuntimeError, match="not calibrated"):
        _ = empty.beta


def test_an_env_from_make_env_stands_for_its_name(team):
    """Functions that play fresh episodes take an env name or an env that ``make_env`` built (the same
    episodes either way); anything else is refused with the types accepted."""
    env = make_env(ENV, max_cycles=10)
    attack = make_attack("random", team=team, env_name=env, compromised="agent_0", rate=0.5)
    assert attack.env_kwargs == {"max_cycles": 10}
    by_env = evaluate_attack(env, team, attack, rates=[0.5], n_episodes=3, seed=9)
    by_name = evaluate_attack(
        ENV, team, attack, rates=[0.5], n_episodes=3, seed=9, env_kwargs={"max_cycles": 10}
    )
    assert by_env == by_name
    assert evaluate_team(env, team, n_episodes=2, seed=1) == evaluate_team(
        ENV, team, n_episodes=2, seed=1, env_kwargs={"max_cycles": 10}
    )
    with pytest.raises(
        TypeError, match=r"expected an env name \(one of \[.*\]\) or an env made by .*make_env, got int"
    ):
        evaluate_attack(3, team, attack, rates=[0.5], n_episodes=1)
