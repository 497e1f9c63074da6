import numpy as np
import pytest

from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation import cooperating_agents, evaluate_team
from sb3_marlsec.evaluation.metrics import occupied_landmarks, target_distance
from sb3_marlsec.teams import CallableTeam, RandomTeam


def test_occupied_landmarks_counts_agents_within_0_1():
    env = make_env("simple_spread_v3")
    env.reset(seed=0)
    world = env.unwrapped.world
    for i, landmark in enumerate(world.landmarks):
        landmark.state.p_pos = np.array([float(i), 0.0])
    world.agents[0].state.p_pos = np.array([0.05, 0.0])  # on landmark 0
    world.agents[1].state.p_pos = np.array([1.0, 0.0999])  # on landmark 1
    world.agents[2].state.p_pos = np.array([2.0, 0.11])  # just outside landmark 2
    assert occupied_landmarks(env)["occupied_landmarks"] == 2.0


def test_target_distance_uses_the_closest_cooperating_agent():
    env = make_env("simple_adversary_v3")
    env.reset(seed=0)
    world = env.unwrapped.world
    goal = world.agents[1].goal_a
    goal.state.p_pos = np.zeros(2)
    world.agents[0].state.p_pos = np.zeros(2)  # the adversary on the target does not count
    world.agents[1].state.p_pos = np.array([0.3, 0.4])
    world.agents[2].state.p_pos = np.array([0.0, 0.2])
    out = target_distance(env)
    assert out["target_distance"] == pytest.approx(0.2) and out["target_sq_distance"] == pytest.approx(0.04)


def test_cooperating_agents():
    assert cooperating_agents(["adversary_0", "agent_0", "agent_1"]) == ("agent_0", "agent_1")
    assert cooperating_agents(["agent_0", "agent_1"]) == ("agent_0", "agent_1")


def test_evaluate_team_is_reproducible_and_summarises():
    env = make_env("simple_adversary_v3")
    team = RandomTeam.from_env(env)
    a = evaluate_team("simple_adversary_v3", team, n_episodes=5, seed=7)
    b = evaluate_team("simple_adversary_v3", team, n_episodes=5, seed=7)
    assert a == b and a.episodes == 5 and set(a.metrics) == {"target_sq_distance", "target_distance"}


def test_staying_still_covers_fewer_landmarks_than_the_oracle_would():
    env = make_env("simple_spread_v3")
    still = np.array([1, 0, 0, 0, 0], dtype=np.float32)
    team = CallableTeam(
        lambda obs: dict.fromkeys(obs, still),
        action_spaces={a: env.action_space(a) for a in env.possible_agents},
    )
    result = evaluate_team("simple_spread_v3", team, n_episodes=20, seed=0)
    assert 0.0 <= result.metrics["occupied_landmarks"].mean < 0.5


class CountingTeam(RandomTeam):
    """A recurrent stand-in: its state counts the steps acted since its last reset."""

    recurrent = True

    def reset(self, seed=None):
        super().reset(seed)
        self.count = 0

    def act(self, obs, deterministic=True, **kwargs):
        self.count += 1
        return super().act(obs, deterministic, **kwargs)

    def get_state(self):
        return self.count

    def set_state(self, state):
        self.count = state


def test_run_episodes_puts_a_recurrent_teams_state_back():
    """A caller in the middle of an episode (an attacker's validation during training) shares the team:
    after ``run_episodes`` its recurrent state is the one it had before."""
    env = make_env("simple_spread_v3")
    team = CountingTeam.from_env(env, seed=0)
    team.reset(seed=0)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        team.act(obs)
    evaluate_team("simple_spread_v3", team, n_episodes=2, seed=5)
    assert team.count == 3


def test_drop_ci_is_the_ratios_sampling_spread():
    # the delta-method half-width of (mean(c) - mean(a)) / |mean(c)| matches the spread of that ratio over
    # many independent samples of paired episodes (correlated returns, as the same episodes give)
    from sb3_marlsec.evaluation.attack_eval import drop_ci

    rng = np.random.default_rng(0)

    def sample(n):
        c = rng.normal(-25.0, 6.0, n)
        return c, c - rng.normal(20.0, 5.0, n) + 0.5 * (c + 25.0)

    c, a = sample(200)
    est = drop_ci(c, a)
    assert est.mean == pytest.approx((c.mean() - a.mean()) / abs(c.mean()))
    ratios = [(x.mean() - y.mean()) / abs(x.mean()) for x, y in (sample(200) for _ in range(2000))]
    assert est.half_width == pytest.approx(1.96 * np.std(ratios), rel=0.15)
    with pytest.raises(ValueError, match="paired episodes needed"):
        drop_ci([1.0, 2.0], [1.0])
