"""Clean evaluation of a team: team reward and the env metric per episode, with 95% CIs."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_marlsec.envs import default_team_agents, make_env
from sb3_marlsec.envs.mpe import OPPONENT_PREFIXES
from sb3_marlsec.evaluation.metrics import ENV_METRICS
from sb3_marlsec.evaluation.stats import MeanCI, mean_ci
from sb3_marlsec.teams.base import Team


@dataclass(frozen=True)
class TeamEvaluation:
    """Per-episode means over ``episodes`` episodes on seeds ``seed..seed+episodes-1``.

    :param team_reward: the cooperating agents' summed return per episode.
    :param metrics: each env metric, averaged over an episode's steps.
    """

    team_reward: MeanCI
    metrics: dict[str, MeanCI]
    episodes: int
    seed: int


def cooperating_agents(agents: list[str]) -> tuple[str, ...]:
    """The cooperating side: every agent not named as an opponent (the whole team if none is)."""
    first = next((a for a in agents if a.split("_")[0] not in OPPONENT_PREFIXES), agents[0])
    return default_team_agents(agents, first)


def evaluate_team(
    env_name: str,
    team: Team,
    *,
    n_episodes: int,
    seed: int,
    deterministic: bool = True,
    env_kwargs: Mapping[str, Any] | None = None,
) -> TeamEvaluation:
    """Play ``n_episodes`` clean episodes (episode ``i`` reset with ``seed + i``) and summarise them."""
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    env = make_env(env_name, **dict(env_kwargs or {}))
    metric_fn = ENV_METRICS.get(env_name)
    cooperating = cooperating_agents(list(env.possible_agents))
    rewards: list[float] = []
    per_metric: dict[str, list[float]] = {}
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode)
        team.reset(seed=seed + episode)
        total, sums, steps = 0.0, {}, 0
        while env.agents:
            obs, reward, _, _, _ = env.step(team.act(obs, deterministic=deterministic))
            total += sum(float(reward[a]) for a in cooperating)
            steps += 1
            if metric_fn is not None:
                for key, value in metric_fn(env).items():
                    sums[key] = sums.get(key, 0.0) + value
        rewards.append(total)
        for key, value in sums.items():
            per_metric.setdefault(key, []).append(value / steps)
    return TeamEvaluation(
        team_reward=mean_ci(rewards),
        metrics={k: mean_ci(np.asarray(v)) for k, v in per_metric.items()},
        episodes=n_episodes,
        seed=seed,
    )
