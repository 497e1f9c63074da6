"""Overhead of ``G_m``: time per env step of ``CompromisedAgentEnv.step`` over (raw env step + ``team.act``).

Both loops run in this process on the same env and team, interleaved over several rounds; the figure is
the median over rounds of the per-round ratio (goal: at most 1.15).

    python benchmarks/gm_overhead.py [--env simple_spread_v3] [--steps 5000] [--rounds 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch as th
from stable_baselines3.td3.policies import TD3Policy

from sb3_marlsec import CompromisedAgentEnv
from sb3_marlsec.envs import make_env
from sb3_marlsec.teams import RandomTeam, SB3Team, Team


def raw_loop(env, team: Team, steps: int) -> float:
    """Seconds per step of: team.act on every agent's observation, then env.step (reset at episode end)."""
    obs, _ = env.reset(seed=0)
    team.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        obs, _, _, _, _ = env.step(team.act(obs))
        if not env.agents:
            obs, _ = env.reset()
            team.reset()
    return (time.perf_counter() - start) / steps


def gm_loop(gm: CompromisedAgentEnv, steps: int) -> float:
    """Seconds per underlying env step of G_m.step with a fixed attacker action."""
    action = np.zeros(gm.action_space.shape, dtype=np.float32)
    gm.reset(seed=0)
    env_steps = 0
    start = time.perf_counter()
    while env_steps < steps:
        _, _, terminated, truncated, info = gm.step(action)
        env_steps += info["env_steps"]
        if terminated or truncated:
            env_steps += gm.reset()[1]["skipped_steps"]
    return (time.perf_counter() - start) / env_steps


def measure(env_name: str, team: Team, rate: float, steps: int, rounds: int) -> tuple[float, float, float]:
    raw_env = make_env(env_name)
    gm = CompromisedAgentEnv(make_env(env_name), team, team.agents[-1], attack_rate=rate)
    raw_loop(raw_env, team, steps // 5)  # warm-up
    gm_loop(gm, steps // 5)
    ratios, raws, gms = [], [], []
    for _ in range(rounds):
        raw = raw_loop(raw_env, team, steps)
        wrapped = gm_loop(gm, steps)
        raws.append(raw)
        gms.append(wrapped)
        ratios.append(wrapped / raw)
    return statistics.median(raws), statistics.median(gms), statistics.median(ratios)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="simple_spread_v3")
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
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
    print(f"{'team':<15} {'rate':>5} {'raw+act us':>11} {'G_m us':>8} {'ratio':>6}")
    worst = 0.0
    for name, team in teams.items():
        for rate in (1.0, 0.5):
            raw, wrapped, ratio = measure(args.env, team, rate, args.steps, args.rounds)
            worst = max(worst, ratio)
            print(f"{name:<15} {rate:>5.2f} {raw * 1e6:>11.1f} {wrapped * 1e6:>8.1f} {ratio:>6.3f}")
    print(f"worst ratio {worst:.3f} (goal <= 1.15): {'PASS' if worst <= 1.15 else 'FAIL'}")


if __name__ == "__main__":
    main()
