"""``SB3Team.act`` against the plain SB3 way (``policy.predict`` per agent), in the same process.

python benchmarks/team_act_speed.py [--env simple_spread_v3] [--calls 3000]
"""

from __future__ import annotations

import argparse
import time

import torch as th
from stable_baselines3.td3.policies import TD3Policy

from sb3_marlsec.envs import make_env
from sb3_marlsec.teams import SB3Team


def per_call(fn, calls: int) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - start) / calls


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="simple_spread_v3")
    parser.add_argument("--calls", type=int, default=3000)
    args = parser.parse_args()
    th.set_num_threads(1)
    th.manual_seed(0)
    env = make_env(args.env)
    obs, _ = env.reset(seed=0)
    agents = env.possible_agents

    def policy():
        return TD3Policy(
            env.observation_space(agents[0]), env.action_space(agents[0]), lambda _: 1e-3, net_arch=[64, 64]
        )

    for label, team in (
        ("per-agent", SB3Team({a: policy() for a in agents})),
        ("shared", SB3Team(policy(), agents=agents)),
    ):

        def baseline(team=team):
            return {
                a: team.policies[team.agent_policy[a]].predict(obs[a], deterministic=True)[0] for a in agents
            }

        base = per_call(baseline, args.calls)
        ours = per_call(lambda team=team: team.act(obs), args.calls)
        print(
            f"{label:<9} predict-per-agent {base * 1e6:7.1f} us   SB3Team.act {ours * 1e6:7.1f} us   "
            f"speed-up {base / ours:.2f}x"
        )


if __name__ == "__main__":
    main()
