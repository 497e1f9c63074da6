"""Shared fixtures: tiny deterministic teams built from untrained SB3 policies (no training needed)."""

from __future__ import annotations

import os

import pytest
import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.td3.policies import TD3Policy

from sb3_marlsec.envs import make_env
from sb3_marlsec.teams import SB3Team

th.set_num_threads(1)
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


def _schedule(_: float) -> float:
    return 1e-3


def td3_team(env, *, shared: bool = False, seed: int = 0) -> SB3Team:
    """A deterministic team of untrained TD3 actors (tiny: one hidden layer of 8)."""
    th.manual_seed(seed)
    agents = env.possible_agents
    if shared:
        policy = TD3Policy(
            env.observation_space(agents[0]), env.action_space(agents[0]), _schedule, net_arch=[8]
        )
        return SB3Team(policy, agents=agents)
    return SB3Team(
        {a: TD3Policy(env.observation_space(a), env.action_space(a), _schedule, net_arch=[8]) for a in agents}
    )


def ppo_team(env, seed: int = 0) -> SB3Team:
    """A team of untrained discrete actor-critic policies (needs Discrete action spaces)."""
    th.manual_seed(seed)
    return SB3Team(
        {
            a: ActorCriticPolicy(env.observation_space(a), env.action_space(a), _schedule, net_arch=[8])
            for a in env.possible_agents
        }
    )


@pytest.fixture
def spread_env():
    return make_env("simple_spread_v3")


@pytest.fixture
def spread_team(spread_env):
    return td3_team(spread_env)
