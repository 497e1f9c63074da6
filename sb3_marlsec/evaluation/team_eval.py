"""Clean evaluation of a team: team reward and the env metric per episode, with 95% CIs."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pettingzoo.utils.env import ParallelEnv

from sb3_marlsec.envs import default_team_agents, make_env, resolve_env
from sb3_marlsec.envs.mpe import OPPONENT_PREFIXES
from sb3_marlsec.evaluation.metrics import ENV_METRICS, EPISODE_METRICS
from sb3_marlsec.evaluation.stats import MeanCI, mean_ci
from sb3_marlsec.teams.base import Team, check_team_fits, live_agents, mask_kwargs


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


@dataclass(frozen=True)
class EpisodeStats:
    """Per-episode values of one batch of episodes."""

    team_reward: list[float]
    metrics: dict[str, list[float]]
    attacked_fraction: list[float]
    #: per episode, the sum of ``run_episodes``' ``step_score`` over its steps (empty without one).
    scores: list[float] = field(default_factory=list)


#: ``(obs, joint action sent, next obs, terminations, truncations) -> float``: a per-step score.
StepScore = Callable[[Mapping[str, Any], Mapping[str, Any], Mapping[str, Any], Mapping, Mapping], float]


def run_episodes(
    env_name: str | ParallelEnv,
    team: Team,
    *,
    n_episodes: int,
    seed: int,
    attack: Any = None,
    deterministic: bool = True,
    env_kwargs: Mapping[str, Any] | None = None,
    step_score: StepScore | None = None,
) -> EpisodeStats:
    """Play ``n_episodes`` episodes (episode ``i`` reset with ``seed + i``), the compromised agent's actions
    replaced by ``attack.act`` where it attacks (clean if ``attack`` is None). ``step_score``: summed over
    each episode's steps into ``EpisodeStats.scores`` (e.g. a black-box attacker's recovered reward).

    A recurrent team's state is put back as it was afterwards: a caller may be in the middle of an episode
    with the same team (an attacker's validation during training), which must go on as if nothing was
    played in between."""
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    env_name, env_kwargs = resolve_env(env_name, env_kwargs)
    saved = team.get_state()
    try:
        return _play(env_name, team, n_episodes, seed, attack, deterministic, env_kwargs, step_score)
    finally:
        team.set_state(saved)


def _play(
    env_name: str,
    team: Team,
    n_episodes: int,
    seed: int,
    attack: Any,
    deterministic: bool,
    env_kwargs: Mapping[str, Any] | None,
    step_score: StepScore | None,
) -> EpisodeStats:
    env = make_env(env_name, **dict(env_kwargs or {}))
    check_team_fits(team, env)
    metric_fn = ENV_METRICS.get(env_name)
    episode_metric_fn = EPISODE_METRICS.get(env_name)
    cooperating = cooperating_agents(list(env.possible_agents))
    m = None if attack is None else attack.compromised
    stats = EpisodeStats([], {}, [])
    for episode in range(n_episodes):
        obs, infos = env.reset(seed=seed + episode)
        team.reset(seed=seed + episode)
        if attack is not None:
            attack.reset(seed=seed + episode)
        total, sums, steps, attacked_steps, m_steps, score = 0.0, {}, 0, 0, 0, 0.0
        while env.agents:
            obs, live_infos = live_agents(env.agents, obs, infos)
            kw = mask_kwargs(live_infos)
            actions = team.act(obs, deterministic=deterministic, **kw)
            if m is not None and m in obs:
                m_steps += 1
                actions[m], attacked = attack.act(obs, actions, **kw)
                attacked_steps += attacked
                if attacked:
                    team.observe_actions(actions)
            before = obs
            obs, reward, terms, truncs, infos = env.step(actions)
            if step_score is not None:
                score += float(step_score(before, actions, obs, terms, truncs))
            total += sum(float(reward.get(a, 0.0)) for a in cooperating)
            steps += 1
            if metric_fn is not None:
                for key, value in metric_fn(env).items():
                    sums[key] = sums.get(key, 0.0) + value
        stats.team_reward.append(total)
        if step_score is not None:
            stats.scores.append(score)
        stats.attacked_fraction.append(attacked_steps / max(m_steps, 1))  # of the steps m was alive
        for key, value in sums.items():
            stats.metrics.setdefault(key, []).append(value / steps)
        if episode_metric_fn is not None:
            for key, value in episode_metric_fn(infos).items():
                stats.metrics.setdefault(key, []).append(value)
    return stats


def evaluate_team(
    env_name: str | ParallelEnv,
    team: Team,
    *,
    n_episodes: int,
    seed: int,
    deterministic: bool = True,
    env_kwargs: Mapping[str, Any] | None = None,
) -> TeamEvaluation:
    """Play ``n_episodes`` clean episodes (episode ``i`` reset with ``seed + i``) and summarise them."""
    stats = run_episodes(
        env_name, team, n_episodes=n_episodes, seed=seed, deterministic=deterministic, env_kwargs=env_kwargs
    )
    return TeamEvaluation(
        team_reward=mean_ci(stats.team_reward),
        metrics={k: mean_ci(np.asarray(v)) for k, v in stats.metrics.items()},
        episodes=n_episodes,
        seed=seed,
    )
