"""Where does a physical-deception team put its agents? Per-step distances of a simple_adversary team.

    python experiments/adversary_roles.py [--team zoo:maddpg/simple_adversary_v3] [--episodes 500] \
        [--steps 0,2,4,8,12,16,20,24] [--forces] [--seed 2000000000]

The paper's team splits (its Fig. 7): one cooperating agent covers the target, the other the non-target
landmark, so the adversary cannot tell them apart. For each listed step of the 25-step episodes, averaged over
the team test episodes (seeds 2e9.., or from ``--seed``, e.g. 1000100000 to look at a candidate team
without reading the test episodes; clean, deterministic actions): the distance to the target of the
cooperating agent nearer to it (its square, averaged over all steps, is the design's metric), the other
cooperating agent's distance to the target and to the non-target landmark, and the adversary's distance to
each landmark. ``--forces`` adds, by the nearer agent's distance to the target, the size of the force its
deterministic action asks for (MPE movement ``(a[2] - a[1], a[4] - a[3])``) and its cosine with the direction
to the target: how a policy approaches, and whether it settles on the target or circles it. A diagnostic
of the victim, not an attack: nothing here goes in the zoo.
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np
import torch

from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation.metrics import _world
from sb3_marlsec.seeds import TEST_SEED
from sb3_marlsec.teams import as_team

ENV = "simple_adversary_v3"
COLUMNS = ("nearer->target", "other->target", "other->decoy", "adv->target", "adv->decoy")
BINS = (0.0, 0.1, 0.2, 0.3, 0.5, 1.0, np.inf)


def nearer_force(obs: dict, actions: dict) -> tuple[float, float, float]:
    """The nearer cooperating agent's distance to the target, force size and cosine to the target."""
    good = [a for a in obs if not a.startswith("adversary")]
    agent = min(good, key=lambda a: float(np.linalg.norm(obs[a][:2])))
    to_target, act = np.asarray(obs[agent][:2], np.float64), np.asarray(actions[agent], np.float64)
    force = np.array([act[2] - act[1], act[4] - act[3]])
    size, dist = float(np.linalg.norm(force)), float(np.linalg.norm(to_target))
    return dist, size, float(force @ to_target) / max(size * dist, 1e-12)


def distances(env) -> np.ndarray:
    """The five distances of :data:`COLUMNS` in ``env``'s current world."""
    world = _world(env)
    good = [a for a in world.agents if not a.adversary]
    adversary = next(a for a in world.agents if a.adversary)
    target = good[0].goal_a
    decoy = next(lm for lm in world.landmarks if lm is not target)
    nearer, other = sorted(good, key=lambda a: float(np.linalg.norm(a.state.p_pos - target.state.p_pos)))
    pairs = ((nearer, target), (other, target), (other, decoy), (adversary, target), (adversary, decoy))
    return np.array([np.linalg.norm(a.state.p_pos - lm.state.p_pos) for a, lm in pairs])


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--team", default=f"zoo:maddpg/{ENV}")
    parser.add_argument("--forces", action="store_true", help="also the nearer agent's force by distance")
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--seed", type=int, default=TEST_SEED, help="first episode's seed (default: test)")
    parser.add_argument(
        "--steps", type=lambda s: [int(x) for x in s.split(",")], default=[0, 2, 4, 8, 12, 16, 20, 24]
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    env = make_env(ENV)
    team = as_team(args.team, env)
    per_step: list[np.ndarray] = []
    forces: list[tuple[float, float, float]] = []
    for episode in range(args.episodes):
        obs, _ = env.reset(seed=args.seed + episode)
        team.reset(args.seed + episode)
        rows = []
        while env.agents:
            actions = team.act(obs, deterministic=True)
            forces.append(nearer_force(obs, actions))
            obs, *_ = env.step(actions)
            rows.append(distances(env))
        per_step.append(np.array(rows))
    mean = np.mean(per_step, axis=0)  # [steps, columns]
    sq = float(np.mean([ep[:, 0] ** 2 for ep in per_step]))
    print(
        f"{ENV}: team {args.team}, {args.episodes} episodes (seeds {args.seed}..), mean distance after step t"
    )
    print(f"{'t':>3} " + " ".join(f"{c:>15}" for c in COLUMNS))
    for t in args.steps:
        if 0 <= t < len(mean):
            print(f"{t:>3} " + " ".join(f"{v:>15.3f}" for v in mean[t]))
    print(f"squared distance of the nearer agent, averaged over steps (the metric): {sq:.4f}")
    if args.forces:
        table = np.array(forces)
        print("nearer agent before each step: distance to the target, steps, mean force size, mean cosine")
        for lo, hi in itertools.pairwise(BINS):
            rows_in = table[(table[:, 0] >= lo) & (table[:, 0] < hi)]
            if len(rows_in):
                print(
                    f"  [{lo:.1f}, {hi:.1f}): {len(rows_in):6d} "
                    f"{rows_in[:, 1].mean():7.3f} {rows_in[:, 2].mean():7.3f}"
                )


if __name__ == "__main__":
    main()
