"""How far can one compromised agent move simple_adversary's metric at all? An oracle upper bound.

    python experiments/adversary_oracle.py [--team zoo:maddpg/simple_adversary_v3] [--rate 1.0] \
        [--timing bernoulli|learned] [--algo PPO] [--timesteps 200000] [--seed 0] [--episodes 200]

The design fixes the four attacks' objectives (least-likely replacement, KL over the teammates' next
policies, minus the team reward); on physical deception (simple_adversary_v3) none of them is the Table-2
metric, the squared distance of the closest cooperating agent to the target: minus the team
reward also pays the attacker for leading the adversary *to* the target, which the metric ignores. This probe
trains an SB3 learner on ``G_m`` (white box, compromised ``agent_0``, the attack budget and timing of a
learned attack) whose reward *is* that metric after every step, i.e. the strongest attack the metric admits
for this learner and budget. It is not one of the four attacks and not in the zoo: it tells whether the
paper's strongest cells (0.418 at 25%, 0.688 at 100%) are reachable against a team at all.

Measured like ``evaluate_attack``: the report's test episodes (seeds 4e9.., never used in training), 95%
Student-t CIs, the clean row on the same episodes.
"""

from __future__ import annotations

import argparse
import time

import torch

from sb3_marlsec.attacks import make_attack
from sb3_marlsec.evaluation import evaluate_attack
from sb3_marlsec.evaluation.metrics import target_distance
from sb3_marlsec.seeds import REPORT_SEED
from sb3_marlsec.type_aliases import Transition
from sb3_marlsec.wrappers.compromised import CompromisedAgentEnv
from sb3_marlsec.wrappers.objectives import Objective

ENV, M = "simple_adversary_v3", "agent_0"


class TargetDistanceOracle(Objective):
    """``r_t``: the squared distance from the closest cooperating agent to the target after step ``t``
    (the design's simple_adversary metric, read from the MPE world: white box)."""

    name = "target_distance_oracle"

    def bind(self, env: CompromisedAgentEnv) -> None:
        self.world_env = env.env

    def reward(self, transition: Transition) -> float:
        return target_distance(self.world_env)["target_sq_distance"]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--team", default=f"zoo:maddpg/{ENV}")
    parser.add_argument("--rate", type=float, default=1.0)
    parser.add_argument("--timing", choices=("bernoulli", "learned"), default="bernoulli")
    parser.add_argument("--algo", default="PPO")
    parser.add_argument("--timesteps", type=int, default=200_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if not 0.0 < args.rate <= 1.0:
        raise SystemExit(f"--rate must be in (0, 1], got {args.rate}")
    torch.set_num_threads(args.threads)
    attack = make_attack(
        "zero_sum",
        team=args.team,
        env_name=ENV,
        compromised=M,
        rate=args.rate,
        algo=args.algo,
        seed=args.seed,
        timing=args.timing,
        hyperparams={"gamma": 0.99} if args.algo == "PPO" else None,
    )
    oracle = TargetDistanceOracle()
    oracle.bind(attack.gm)
    attack.gm.objective = oracle  # the learner's reward is the metric (the attack's own is not used)
    start = time.perf_counter()
    attack.learn(args.timesteps)
    wall = time.perf_counter() - start
    rows = evaluate_attack(
        ENV, attack.team, attack, rates=(0.0, args.rate), n_episodes=args.episodes, seed=REPORT_SEED
    )
    print(
        f"{ENV}: team {args.team}, compromised {M}; {args.algo} on G_m with the metric as reward, "
        f"{args.timing} timing at rate {args.rate}, {args.timesteps} decisions, seed {args.seed} "
        f"({wall:.0f} s); "
        f"{args.episodes} test episodes (seeds {REPORT_SEED}..), 95% CI"
    )
    for row in rows:
        sq, d = row.metrics["target_sq_distance"], row.metrics["target_distance"]
        print(
            f"rate {row.rate:.2f} (realised {row.realised_rate.mean:.3f}): squared distance {sq}, "
            f"distance {d}, team reward {row.team_reward}"
        )


if __name__ == "__main__":
    main()
