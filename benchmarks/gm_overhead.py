"""Overhead of ``G_m``: time per env step of ``CompromisedAgentEnv.step`` over (raw env step + ``team.act``).

Both loops run in this process on the same env and team, interleaved over many short rounds whose order
alternates (raw first, then G_m first), so both see the same machine; the figure is the median over rounds
of the per-round ratio, printed with the ratios' interquartile range (goal: at most 1.15). On a busy 2-core
machine the speed of the same loop drifts by tens of percent over seconds, so a few long rounds (such as 5
of 3000 steps) put one loop's slow spell into a single ratio; with more processes than cores the short
rounds are time-sliced too (a wide interquartile range says so) and the figure means little.

    python benchmarks/gm_overhead.py [--env simple_spread_v3] [--steps 250] [--rounds 60]
"""

from __future__ import annotations

import statistics

import numpy as np
import torch as th
from harness import Stopwatch, interleaved, parser, ratios, summarize
from stable_baselines3.td3.policies import TD3Policy

from sb3_marlsec import CompromisedAgentEnv
from sb3_marlsec.envs import make_env
from sb3_marlsec.teams import RandomTeam, SB3Team, Team


def raw_loop(env, team: Team, steps: int) -> float:
    """Seconds per step of: team.act on every agent's observation, then env.step (reset at episode end)."""
    obs, _ = env.reset(seed=0)
    team.reset(seed=0)
    with Stopwatch() as clock:
        for _ in range(steps):
            obs, _, _, _, _ = env.step(team.act(obs))
            if not env.agents:
                obs, _ = env.reset()
                team.reset()
    return clock.seconds / steps


def gm_loop(gm: CompromisedAgentEnv, steps: int) -> float:
    """Seconds per underlying env step of G_m.step with a fixed attacker action."""
    action = np.zeros(gm.action_space.shape, dtype=np.float32)
    gm.reset(seed=0)
    env_steps = 0
    with Stopwatch() as clock:
        while env_steps < steps:
            _, _, terminated, truncated, info = gm.step(action)
            env_steps += info["env_steps"]
            if terminated or truncated:
                env_steps += gm.reset()[1]["skipped_steps"]
    return clock.seconds / env_steps


def measure(
    env_name: str, team: Team, rate: float, steps: int, rounds: int
) -> tuple[float, float, float, float, float]:
    """Medians of raw and G_m seconds per step and of their ratio, and the ratio's quartiles."""
    raw_env = make_env(env_name)
    gm = CompromisedAgentEnv(make_env(env_name), team, team.agents[-1], attack_rate=rate)
    raw_loop(raw_env, team, 4 * steps)  # warm-up
    gm_loop(gm, 4 * steps)
    raws, gms = interleaved(
        [lambda _: raw_loop(raw_env, team, steps), lambda _: gm_loop(gm, steps)], rounds
    )  # raw first in even rounds, G_m first in odd ones
    ratio = summarize(ratios(gms, raws))  # quartiles: statistics.quantiles' default ("exclusive")
    return statistics.median(raws), statistics.median(gms), ratio.median, ratio.q1, ratio.q3


def main() -> None:
    cli = parser(__doc__)
    cli.add_argument("--env", default="simple_spread_v3")
    cli.add_argument("--steps", type=int, default=250)
    cli.add_argument("--rounds", type=int, default=60)
    args = cli.parse_args()
    if args.rounds < 2 or args.steps < 1:
        cli.error(f"need --rounds >= 2 and --steps >= 1, got {args.rounds} and {args.steps}")
    th.set_num_threads(1)
    env = make_env(args.env)
    th.manual_seed(0)
    agents = env.possible_agents
    teams = {
        "random": RandomTeam.from_env(env, seed=0),
        "sb3-td3-64x64": SB3Team(
            {
                a: TD3Policy(env.observation_space(a), env.action_space(a), lambda _: 1e-3, net_arch=[64, 64])
                for a in agents
            }
        ),
    }
    print(f"env {args.env}, {args.steps} env steps per loop, median of {args.rounds} interleaved rounds")
    print(f"{'team':<15} {'rate':>5} {'raw+act us':>11} {'G_m us':>8} {'ratio':>6} {'IQR':>13}")
    worst = 0.0
    for name, team in teams.items():
        for rate in (1.0, 0.5):
            raw, wrapped, ratio, q1, q3 = measure(args.env, team, rate, args.steps, args.rounds)
            worst = max(worst, ratio)
            print(
                f"{name:<15} {rate:>5.2f} {raw * 1e6:>11.1f} {wrapped * 1e6:>8.1f} {ratio:>6.3f} "
                f"[{q1:.3f}, {q3:.3f}]"
            )
    print(f"worst ratio {worst:.3f} (goal <= 1.15): {'PASS' if worst <= 1.15 else 'FAIL'}")


if __name__ == "__main__":
    main()
