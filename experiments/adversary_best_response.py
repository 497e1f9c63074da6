"""Do MADDPG's cooperating agents find their best response on simple_adversary against a fixed adversary?

    python experiments/adversary_best_response.py [--team zoo:maddpg/simple_adversary_v3] \
        [--timesteps 1500000] [--learning-rate 0.01] [--train-freq 100] [--seed 0] [--episodes 200]

``experiments/adversary_scripted.py`` shows that scripting the nearer agent alone to push at the target
raises the zoo team's reward by a quarter against the same adversary, so the trained agents do not
best-respond to each other. This diagnostic asks whether MADDPG (Lowe et al. 2017) finds that response
when the game is made easier: its actors start from the team's, the adversary's actor is frozen (its
gradient is zeroed, so Adam never moves it) and only the two cooperating agents learn, against a fixed
opponent policy, i.e. a cooperative two-agent problem. (In training the adversary still explores with
MADDPG's Gumbel noise, as everyone does; the evaluation plays every agent's deterministic action.) Every
100,000 env steps it prints the validation squared distance (the design's metric) and team reward on the
team validation episodes (seeds 1e9..). The critics start from scratch. A diagnostic of the trainer, not a
victim: nothing here goes in the zoo.
"""

from __future__ import annotations

import argparse
import time

import torch as th

from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation import evaluate_team
from sb3_marlsec.marl import MADDPG
from sb3_marlsec.seeds import VALIDATION_SEED
from sb3_marlsec.teams import as_team

ENV = "simple_adversary_v3"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--team", default=f"zoo:maddpg/{ENV}")
    parser.add_argument("--timesteps", type=int, default=1_500_000)
    parser.add_argument("--learning-rate", type=float, default=0.01)
    parser.add_argument("--train-freq", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=200)
    args = parser.parse_args()
    th.set_num_threads(1)
    team = as_team(args.team, make_env(ENV))
    algo = MADDPG(ENV, seed=args.seed, train_freq=args.train_freq, learning_rate=args.learning_rate)
    if tuple(team.layout.agents) != algo.layout.agents:
        raise ValueError(f"team agents {team.layout.agents} differ from the env's {algo.layout.agents}")
    algo.actor.load_state_dict(team.actor.state_dict())
    algo.actor_target.load_state_dict(team.actor.state_dict())
    keep = th.tensor([0.0 if a.startswith("adversary") else 1.0 for a in algo.layout.agents]).view(-1, 1, 1)
    for param in algo.actor.parameters():
        param.register_hook(lambda grad: grad * keep)
    print(
        f"{ENV}: cooperating agents from {args.team} keep learning (MADDPG, lr {args.learning_rate}, "
        f"train_freq {args.train_freq}, seed {args.seed}), the adversary frozen; validation "
        f"{args.episodes} episodes (seeds {VALIDATION_SEED}..), 95% CI"
    )
    start = time.perf_counter()
    for done in range(100_000, args.timesteps + 1, 100_000):
        algo.learn(done)
        result = evaluate_team(ENV, algo.team, n_episodes=args.episodes, seed=VALIDATION_SEED)
        print(
            f"{done:>9,} steps ({time.perf_counter() - start:4.0f} s): squared distance "
            f"{result.metrics['target_sq_distance']}, team reward {result.team_reward}",
            flush=True,
        )


if __name__ == "__main__":
    main()
