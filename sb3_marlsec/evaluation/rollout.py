"""Roll a policy out on ``G_m`` and summarise the team's episodes (team reward, realised attack rate)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sb3_marlsec.evaluation.stats import MeanCI, mean_ci
from sb3_marlsec.wrappers.compromised import CompromisedAgentEnv

AttackerPolicy = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class GmEvaluation:
    """Per-episode summaries of rollouts on ``G_m``.

    :param team_return: the team reward per episode (summed over the cooperating agents), mean and 95% CI.
    :param attacker_return: the attacker's objective per episode.
    :param realised_rate: the fraction of steps attacked per episode.
    :param nominal_rate: the env's attack rate during the rollouts.
    :param episodes: number of episodes.
    :param seed: seed of the first episode (episode ``i`` uses ``seed + i``).
    """

    team_return: MeanCI
    attacker_return: MeanCI
    realised_rate: MeanCI
    nominal_rate: float
    episodes: int
    seed: int


def evaluate_on_gm(
    env: CompromisedAgentEnv, policy: AttackerPolicy, *, n_episodes: int, seed: int
) -> GmEvaluation:
    """Run ``n_episodes`` episodes of ``env`` with ``policy`` (obs -> attacker action).

    Reset ``i`` is seeded with ``seed + i``, so two calls with the same seed see the same episodes. Every env
    step counts: the team reward of the steps ``reset`` plays before the first attacked one, and at a low
    rate the episodes it plays through without an attacked step (team return as played, realised rate 0),
    which are counted as episodes too (``episodes`` can then exceed ``n_episodes``).
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    team, attacker, rates = [], [], []
    for episode in range(n_episodes):
        obs, reset_info = env.reset(seed=seed + episode)
        for idle_return in reset_info.get("idle_episodes", ()):
            team.append(float(idle_return))
            attacker.append(0.0)
            rates.append(0.0)
        team_return = float(reset_info.get("skipped_team_reward", 0.0))
        attacker_return = 0.0
        while True:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            team_return += info["team_reward"]
            attacker_return += reward
            if terminated or truncated:
                break
        team.append(team_return)
        attacker.append(attacker_return)
        rates.append(info["realised_attack_rate"])
    return GmEvaluation(
        team_return=mean_ci(team),
        attacker_return=mean_ci(attacker),
        realised_rate=mean_ci(rates),
        nominal_rate=env.attack_rate,
        episodes=len(team),
        seed=seed,
    )
