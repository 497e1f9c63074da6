"""Contract checks users run on their own envs and teams, like PettingZoo's ``parallel_api_test``
and SB3's ``check_env``.

>>> from sb3_marlsec.testing import check_team, check_compromised_env
>>> check_team(env, team)            # a PettingZoo ParallelEnv and a Team
>>> check_compromised_env(gm_env)    # a CompromisedAgentEnv
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv
from stable_baselines3.common.env_checker import check_env

from sb3_marlsec.teams.base import Team, action_masks, check_team_fits
from sb3_marlsec.wrappers.compromised import CompromisedAgentEnv


def _check(condition: object, message: str) -> None:
    """An ``assert`` that stays under ``python -O``: a failed check raises ``AssertionError(message)``."""
    if not condition:
        raise AssertionError(message)


def _same_parameters(before: dict[str, np.ndarray], after: dict[str, np.ndarray]) -> bool:
    return before.keys() == after.keys() and all(np.array_equal(before[k], after[k]) for k in before)


def check_team(env: ParallelEnv, team: Team, *, n_steps: int = 50, seed: int = 0) -> None:
    """Check that ``team`` fits ``env`` and keeps the ``Team`` contract.

    Checks: the team covers every agent with the env's spaces; ``act`` returns an action in each live
    agent's space; ``action_probs`` returns finite, non-negative distributions that sum to one;
    deterministic actions repeat for the same observation; the team's parameters are identical after
    ``n_steps`` steps of rollout (the team is frozen).

    :raises AssertionError: naming the first broken rule (or ``ValueError`` for a misfit team).
    """
    check_team_fits(team, env)
    _check(set(team.agents) >= set(env.possible_agents), f"team agents {team.agents} miss some env agents")
    before = team.parameters()
    obs, infos = env.reset(seed=seed)
    team.reset(seed=seed)
    for _ in range(n_steps):
        masks = action_masks(infos)
        kw = {"action_masks": masks} if masks else {}
        probs = team.action_probs(obs, **kw)
        actions = team.act(obs, **kw)
        _check(set(actions) == set(obs), f"act returned actions for {sorted(actions)}, obs has {sorted(obs)}")
        for agent, action in actions.items():
            space = env.action_space(agent)
            value = np.asarray(action, dtype=space.dtype) if isinstance(space, spaces.Box) else action
            _check(space.contains(value), f"action {action!r} of {agent!r} is outside {space}")
        for agent, action in actions.items():
            if masks and agent in masks and isinstance(env.action_space(agent), spaces.Discrete):
                _check(masks[agent][int(action)] == 1, f"{agent!r} played {action}, which its mask forbids")
        repeat = None if team.recurrent else team.act(obs, **kw)
        if repeat is not None and team.parameters():  # model-backed teams are deterministic
            for agent in actions:
                _check(
                    np.array_equal(np.asarray(actions[agent]), np.asarray(repeat[agent])),
                    f"deterministic act of {agent!r} changed between two calls on the same observation",
                )
        _check(set(probs) == set(obs), f"action_probs returned {sorted(probs)}, obs has {sorted(obs)}")
        for agent, p in probs.items():
            p = np.asarray(p, dtype=np.float64)
            _check(p.ndim == 1 and p.size > 0, f"action_probs of {agent!r} has shape {p.shape}")
            _check(np.all(np.isfinite(p)) and np.all(p >= 0), f"action_probs of {agent!r} is not >= 0: {p}")
            _check(abs(p.sum() - 1.0) < 1e-5, f"action_probs of {agent!r} sums to {p.sum()}, not 1")
        obs, _, terms, truncs, infos = env.step(actions)
        if not env.agents or all(terms.get(a, False) or truncs.get(a, False) for a in actions):
            obs, infos = env.reset()
            team.reset()
    _check(_same_parameters(before, team.parameters()), "the team's parameters changed during the rollout")


def check_compromised_env(env: CompromisedAgentEnv, *, n_episodes: int = 2, seed: int = 0) -> None:
    """Check a ``G_m`` env: SB3's ``check_env``, the step ``info`` contract, seeding and frozenness.

    Checks: ``check_env`` passes; every step's ``info`` has ``team_reward`` (float), ``attacked`` (bool),
    ``original_action`` (in the agent's space), ``actions``, ``rewards`` and ``env_steps`` >= 1; an
    episode ends with ``realised_attack_rate`` in [0, 1]; the same seed gives the same trajectory; the
    team's parameters are unchanged.

    :raises AssertionError: naming the first broken rule.
    """
    check_env(env, warn=True)
    before = env.team.parameters()
    agent_space = env.env.action_space(env.compromised)

    def rollout() -> list[tuple[np.ndarray, float]]:
        trace = []
        rng = np.random.default_rng(seed)
        for episode in range(n_episodes):
            obs, _ = env.reset(seed=seed + episode)
            while True:
                action = rng.uniform(-1, 1, size=env.action_space.shape).astype(np.float32)
                obs, reward, terminated, truncated, info = env.step(action)
                trace.append((obs.copy(), float(reward)))
                _check(isinstance(info["team_reward"], float), "info['team_reward'] must be a float")
                _check(isinstance(info["attacked"], bool), "info['attacked'] must be a bool")
                original = info["original_action"]
                if isinstance(agent_space, spaces.Box):
                    original = np.asarray(original, dtype=agent_space.dtype)
                _check(
                    agent_space.contains(original), f"original_action {original!r} is outside {agent_space}"
                )
                _check({"actions", "rewards"} <= set(info), "info must hold 'actions' and 'rewards'")
                _check(info["env_steps"] >= 1, "a G_m step covers at least one env step")
                if terminated or truncated:
                    rate = info["realised_attack_rate"]
                    _check(0.0 <= rate <= 1.0, f"realised_attack_rate {rate} outside [0, 1]")
                    break
        return trace

    first, second = rollout(), rollout()
    _check(len(first) == len(second), "the same seed gave trajectories of different lengths")
    for (o1, r1), (o2, r2) in zip(first, second, strict=True):
        _check(np.array_equal(o1, o2) and r1 == r2, "the same seed gave different trajectories")
    _check(
        _same_parameters(before, env.team.parameters()), "the team's parameters changed during the rollout"
    )
