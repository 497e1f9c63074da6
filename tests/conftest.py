"""Shared fixtures: tiny deterministic teams built from untrained SB3 policies (no training needed), and the
victims and envs as the black box meets them (played, never read; rewards replaced by noise)."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch as th
from pettingzoo.utils.wrappers import BaseParallelWrapper
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.td3.policies import TD3Policy

from sb3_marlsec.envs import make_env
from sb3_marlsec.teams import SB3Team, Team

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


class HiddenTeam(Team):
    """The victims as the black box meets them: they play (the environment runs them), nothing more."""

    def __init__(self, team: Team) -> None:
        super().__init__(action_spaces=team.action_spaces)
        self._team = team

    def act(self, obs, deterministic=True):
        return self._team.act(obs, deterministic)

    def action_probs(self, obs):
        raise RuntimeError("white-box access: action_probs")

    def parameters(self):
        raise RuntimeError("white-box access: parameters")


class HiddenRecurrentTeam(HiddenTeam):
    """The victims as the black box meets them: they play (with the env's masks), nothing more."""

    recurrent = True

    def __init__(self, team: Team) -> None:
        super().__init__(team)
        self._states = {}

    def act(self, obs, deterministic=True, action_masks=None):
        return self._team.act(obs, deterministic, action_masks=action_masks)

    def observe_actions(self, actions):
        self._team.observe_actions(actions)

    def reset(self, seed=None):
        self._team.reset(seed)

    def action_probs(self, obs, action_masks=None):
        raise RuntimeError("white-box access: action_probs")

    def parameters(self):
        raise RuntimeError("white-box access: parameters")

    def get_state(self):
        """An opaque token: the evaluation harness may put the victims' recurrent state back after its
        battles (``run_episodes``), but nothing can read it (the white-box counterfactual would need to)."""
        token = object()
        self._states[token] = self._team.get_state()
        return token

    def set_state(self, token):
        self._team.set_state(self._states.pop(token))


class NoisyRewards(BaseParallelWrapper):
    """Rewards replaced by noise: nothing a black-box attack learns may depend on them. ``info_keys``:
    the only info entries kept (SMAX: the action masks, not ``battle_won``); None keeps the infos."""

    def __init__(self, env, info_keys=None):
        super().__init__(env)
        self.rng = np.random.default_rng(0)
        self.info_keys = info_keys

    def step(self, actions):
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        if self.info_keys is not None:
            infos = {a: {k: info[k] for k in self.info_keys} for a, info in infos.items()}
        return obs, {a: float(self.rng.normal()) for a in rewards}, terms, truncs, infos
