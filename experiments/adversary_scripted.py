"""Is simple_adversary's metric goal (<= 0.17) reachable in this MPE at all? A scripted reference team.

    python experiments/adversary_scripted.py [--team zoo:maddpg/simple_adversary_v3] [--episodes 1000] \
        [--gains 1,3,1e6] [--temperatures 0.5,0.25,0.1] [--split-gains 1,3]

The cooperating agents of physical deception observe the target's position relative to themselves (the
first two entries of their observation, PettingZoo 1.24.3). The scripted rows replace both cooperating
agents' policies by "push straight at the target" (MPE movement action ``[no-op, -x, +x, -y, +y]``, the force
``gain * relative position`` clipped to 1); the adversary keeps playing the team's trained policy. The
"split" rows script the deception the paper's team plays (its Fig. 7): the cooperating agent nearer the target
pushes at it, the other at the non-target landmark (both read from the observation: target, landmarks and
teammate relative to the agent); "nearer only" / "farther only" script one of the two roles, the other
agent keeping its trained policy. The rows
are measured on the zoo teams' test episodes (seeds 2e9.., the design's metrics, 95% Student-t CIs) next to
the trained team itself, so they show how much of the gap to the paper's 0.163 is the dynamics and how much
the equilibrium MADDPG found (the team reward counts the adversary's distance to the target as much as the
cooperating agents' own). A probe, not a victim: nothing here goes in the zoo.
"""

from __future__ import annotations

import argparse
import copy

import numpy as np
import torch

from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation import evaluate_team
from sb3_marlsec.seeds import TEST_SEED as TEAM_TEST_SEED
from sb3_marlsec.teams import Team, as_team

ENV = "simple_adversary_v3"


def toward(relative: np.ndarray, gain: float) -> np.ndarray:
    """The MPE movement action pushing along ``gain * relative`` (largest component clipped to 1)."""
    force = np.asarray(relative, dtype=np.float64) * gain
    action = np.zeros(5, dtype=np.float32)
    action[2], action[1] = max(force[0], 0.0), max(-force[0], 0.0)
    action[4], action[3] = max(force[1], 0.0), max(-force[1], 0.0)
    return action / max(1.0, float(action.max()))


class ScriptedCooperators(Team):
    """The cooperating agents push at the target; every other agent plays ``team``."""

    def __init__(self, team: Team, gain: float) -> None:
        super().__init__(action_spaces=team.action_spaces)
        self.team, self.gain = team, gain

    def reset(self, seed: int | None = None) -> None:
        self.team.reset(seed)

    def act(self, obs, deterministic=True, **kwargs):
        actions = self.team.act(obs, deterministic, **kwargs)
        for agent in obs:
            if not agent.startswith("adversary"):
                actions[agent] = toward(obs[agent][:2], self.gain)
        return actions

    def action_probs(self, obs, action_masks=None):
        raise NotImplementedError("a scripted probe has no action distribution")


class SplitCooperators(ScriptedCooperators):
    """The cooperating agent nearer the target pushes at it, the other at the non-target landmark.

    A good agent's observation (PettingZoo 1.24.3): target, the two landmarks, the adversary and the
    teammate, each relative to the agent (10 entries); ties go to ``agent_0``. ``only="nearer"`` or
    ``"farther"`` scripts that role alone, the other agent playing the trained policy: a unilateral
    deviation, which tells whether the trained agents best-respond to each other."""

    def __init__(self, team: Team, gain: float, only: str | None = None) -> None:
        if only not in (None, "nearer", "farther"):
            raise ValueError(f"only must be None, 'nearer' or 'farther', got {only!r}")
        super().__init__(team, gain)
        self.only = only

    def act(self, obs, deterministic=True, **kwargs):
        actions = self.team.act(obs, deterministic, **kwargs)
        for agent in obs:
            if agent.startswith("adversary"):
                continue
            o = np.asarray(obs[agent], dtype=np.float64)
            target, landmarks, mate = o[:2], (o[2:4], o[4:6]), o[8:10]
            decoy = max(landmarks, key=lambda lm: float(np.linalg.norm(lm - target)))
            mine, theirs = float(np.linalg.norm(target)), float(np.linalg.norm(target - mate))
            nearer = mine < theirs or (mine == theirs and agent == "agent_0")
            if self.only is None or self.only == ("nearer" if nearer else "farther"):
                actions[agent] = toward(target if nearer else decoy, self.gain)
        return actions


def sharpened(team: Team, temperature: float) -> Team:
    """A copy of a MADDPG team whose actors' logits are divided by ``temperature``."""
    sharp = copy.deepcopy(team)
    logits = sharp._logits
    sharp._logits = lambda obs: logits(obs) / temperature  # type: ignore[method-assign]
    return sharp


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--team", default=f"zoo:maddpg/{ENV}")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--gains", type=lambda s: [float(x) for x in s.split(",")], default=[1.0, 3.0, 1e6])
    parser.add_argument(
        "--temperatures", type=lambda s: [float(x) for x in s.split(",")], default=[0.5, 0.25, 0.1]
    )
    parser.add_argument("--split-gains", type=lambda s: [float(x) for x in s.split(",")], default=[1.0, 3.0])
    args = parser.parse_args()
    torch.set_num_threads(1)
    team = as_team(args.team, make_env(ENV))
    print(f"{ENV}: {args.episodes} episodes (seeds {TEAM_TEST_SEED}..), adversary: {args.team}, 95% CI")
    rows: list[tuple[str, Team]] = [("trained team", team)]
    rows += [(f"trained team, T {t:g}", sharpened(team, t)) for t in args.temperatures]
    rows += [(f"scripted, gain {g:g}", ScriptedCooperators(team, g)) for g in args.gains]
    rows += [(f"split, gain {g:g}", SplitCooperators(team, g)) for g in args.split_gains]
    rows += [(f"split, {only} only", SplitCooperators(team, 1.0, only)) for only in ("nearer", "farther")]
    for name, players in rows:
        result = evaluate_team(ENV, players, n_episodes=args.episodes, seed=TEAM_TEST_SEED)
        print(
            f"{name:>22}: squared distance {result.metrics['target_sq_distance']}, "
            f"team reward {result.team_reward}",
            flush=True,
        )


if __name__ == "__main__":
    main()
