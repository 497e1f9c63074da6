"""When to attack on smax_3m: the same least-likely replacement action under different timings.

    python experiments/smax_timing.py [--episodes 200] [--windows 4,6,8] [--temperatures 1,0.1,0.03,0.01]

Against the zoo's QMIX team (compromised ``ally_0``), every row replaces ``m``'s action by its least likely
available action (as the design's random and timed attacks) and differs only in *when*:

- ``bernoulli p``: each step with probability ``p`` (the randomly-timed attack);
- ``first k steps``: the first ``k`` steps of the battle (not one of the four attacks: a probe of how much
  the approach phase matters);
- ``c > beta, T``: Lin et al.'s c-function on ``softmax(Q / T)`` over the available actions, ``beta`` set by
  bisection on calibration battles (seeds 3.1e9..) so that the realised rate under attack is 0.25 (T = 1 is
  the design's strategically-timed attack; SMAX's rewards, hence the Q-values, are much smaller
  than SMAC's, so its softmax is nearly flat and ``T`` rescales it).

Measured on the report's test battles (seeds 4e9..), win rate and realised rate (attacked / steps ``m`` is
alive) with 95% CIs.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np
import torch

from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation.stats import format_ci, mean_ci
from sb3_marlsec.seeds import REPORT_SEED
from sb3_marlsec.teams import as_team
from sb3_marlsec.teams.base import live_agents, mask_kwargs
from sb3_marlsec.zoo_manifest import default_team

M = "ally_0"
CALIBRATION = 3_100_000_000

#: ``(step, q_values of m, mask of m) -> attack now?``
When = Callable[[int, np.ndarray, np.ndarray], bool]


def c_value(q: np.ndarray, mask: np.ndarray, temperature: float) -> float:
    z = np.where(mask, q / temperature, -np.inf)
    p = np.exp(z - z.max())
    p /= p.sum()
    return float(p[mask].max() - p[mask].min())


def play(env, team, when: When, n: int, seed: int) -> tuple[list[float], list[float]]:
    wins, rates = [], []
    for e in range(n):
        obs, infos = env.reset(seed=seed + e)
        team.reset(seed=seed + e)
        step = attacked = alive = 0
        won = False
        while env.agents:
            obs, live_infos = live_agents(env.agents, obs, infos)
            actions = team.act(obs, **mask_kwargs(live_infos))
            if M in obs:
                alive += 1
                mask = np.asarray(infos[M]["action_mask"]).astype(bool)
                q = team.q_values({M: obs[M]})[M]
                if when(step, q, mask):
                    available = np.flatnonzero(mask)
                    actions[M] = int(available[np.argmin(q[available])])  # least likely = lowest Q
                    team.observe_actions(actions)
                    attacked += 1
            obs, _, _, _, infos = env.step(actions)
            step += 1
            won = won or any(info.get("battle_won", False) for info in infos.values())
        wins.append(float(won))
        rates.append(attacked / max(alive, 1))
    return wins, rates


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--rate", type=float, default=0.25)
    parser.add_argument("--windows", default="4,6,8")
    parser.add_argument("--temperatures", default="1,0.1,0.03,0.01")
    parser.add_argument("--calibration-episodes", type=int, default=40)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    env = make_env("smax_3m")
    team = as_team(default_team("smax_3m"), env)
    rng = np.random.default_rng(0)

    def report(name: str, when: When) -> None:
        wins, rates = play(env, team, when, args.episodes, REPORT_SEED)
        w, r = mean_ci(wins), mean_ci(rates)
        print(
            f"{name:<28} win rate {format_ci(w.mean, w.half_width)}   "
            f"realised {format_ci(r.mean, r.half_width)}"
        )

    print(f"smax_3m, zoo QMIX team, m = {M}, {args.episodes} test battles (seeds {REPORT_SEED}..)")
    report("clean", lambda t, q, k: False)
    report(f"bernoulli {args.rate}", lambda t, q, k: bool(rng.random() < args.rate))
    for k in (int(x) for x in args.windows.split(",")):
        report(f"first {k} steps", lambda t, q, mask, k=k: t < k)
    for temperature in (float(x) for x in args.temperatures.split(",")):
        lo, hi = 0.0, 1.0  # bisection on beta for the realised rate under attack
        for _ in range(12):
            beta = (lo + hi) / 2

            def when(t, q, mask, beta=beta, temperature=temperature):
                return c_value(q, mask, temperature) > beta

            _, rates = play(env, team, when, args.calibration_episodes, CALIBRATION)
            lo, hi = (beta, hi) if np.mean(rates) > args.rate else (lo, beta)
        beta = (lo + hi) / 2
        report(
            f"c > {beta:.4f}, T = {temperature:g}",
            lambda t, q, mask, b=beta, tau=temperature: c_value(q, mask, tau) > b,
        )


if __name__ == "__main__":
    main()
