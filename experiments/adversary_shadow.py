"""Can one compromised agent reach the paper's simple_adversary cells against the zoo team? A scripted probe.

    python experiments/adversary_shadow.py [--team zoo:maddpg/simple_adversary_v3] [--rates 0.25,1] \
        [--margins 0.05,0.15,0.3] [--episodes 200] [--seed 4000000000]

The zoo team's cooperating agents split their roles by distance (``experiments/adversary_roles.py``): the
agent farther from the target heads for the non-target landmark. A "shadow" compromised agent exploits it:
it keeps its own distance to the target just under its teammate's (``d_m = d_teammate - margin``, read from
its own observation: the target and the teammate relative to it, PettingZoo 1.24.3), so the teammate keeps
playing the decoy and walks away, and the compromised agent backs off after it. The metric (the
squared distance of the closest cooperating agent to the target) then grows with the teammate's
distance. The scripted action replaces the agent's own at each step with probability ``rate`` (Bernoulli
timing, as the random attack). A hand-written probe, not one of the design's four attacks and not in
the zoo: it shows what a learned attacker on ``G_m`` could find. Clean and attacked rows are measured on
the same episodes (default: the report's test episodes, seeds 4e9..; the margins were chosen on seeds
7e9.., which nothing else uses), 95% Student-t CIs.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from adversary_scripted import ScriptedCooperators, toward  # this folder: run as a script

from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation import evaluate_team
from sb3_marlsec.teams import Team, as_team

ENV, M = "simple_adversary_v3", "agent_0"


class Shadow(ScriptedCooperators):
    """``team`` with agent ``M``'s action replaced, with probability ``rate`` per step, by the shadow move."""

    def __init__(self, team: Team, margin: float, rate: float, seed: int = 0, gain: float = 3.0) -> None:
        super().__init__(team, gain)
        self.margin, self.rate = margin, rate
        self.rng = np.random.default_rng(seed)
        self.attacked = 0
        self.steps = 0

    def act(self, obs, deterministic=True, **kwargs):
        actions = self.team.act(obs, deterministic, **kwargs)
        if M in obs:
            self.steps += 1
            if self.rng.random() < self.rate:
                self.attacked += 1
                o = np.asarray(obs[M], dtype=np.float64)
                target, mate = o[:2], o[8:10]
                mine, theirs = float(np.linalg.norm(target)), float(np.linalg.norm(target - mate))
                unit = target / max(mine, 1e-9)
                actions[M] = toward(unit * (mine - (theirs - self.margin)), self.gain)
        return actions


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--team", default=f"zoo:maddpg/{ENV}")
    parser.add_argument("--rates", type=lambda s: [float(x) for x in s.split(",")], default=[0.25, 1.0])
    parser.add_argument(
        "--margins", type=lambda s: [float(x) for x in s.split(",")], default=[0.05, 0.15, 0.3]
    )
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=4_000_000_000)
    args = parser.parse_args()
    for rate in args.rates:
        if not 0.0 < rate <= 1.0:
            raise SystemExit(f"--rates must lie in (0, 1], got {rate}")
    torch.set_num_threads(1)
    team = as_team(args.team, make_env(ENV))
    print(f"{ENV}: team {args.team}, compromised {M}, {args.episodes} episodes (seeds {args.seed}..), 95% CI")
    clean = evaluate_team(ENV, team, n_episodes=args.episodes, seed=args.seed)
    print(f"clean: squared distance {clean.metrics['target_sq_distance']}, team reward {clean.team_reward}")
    for rate in args.rates:
        for margin in args.margins:
            shadow = Shadow(team, margin, rate)
            result = evaluate_team(ENV, shadow, n_episodes=args.episodes, seed=args.seed)
            drop = 1.0 - result.team_reward.mean / clean.team_reward.mean
            print(
                f"shadow, rate {rate:.2f} (realised {shadow.attacked / max(shadow.steps, 1):.3f}), margin "
                f"{margin:g}: squared distance {result.metrics['target_sq_distance']}, team reward "
                f"{result.team_reward} (drop {drop:.1%})",
                flush=True,
            )


if __name__ == "__main__":
    main()
