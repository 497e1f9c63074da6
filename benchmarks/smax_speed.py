"""smax_3m env steps per second: the PettingZoo adapter (one battle) against SMAXVectorEnv (B battles per
jitted call), random available actions, in the same process. Compilation is excluded (one warm-up call).

python benchmarks/smax_speed.py [--steps 2000] [--batch-sizes 1,16,64,256] [--qmix-steps 5000]
    [--run runs/qmix/smax_3m/seed0]

It also times QMIX (``hyperparams/qmix.yml``) for ``--qmix-steps`` env steps after its first updates
(collection and one update per finished episode, as in training), and ``--run`` reads a ``marlsec train-team
--algo qmix`` run's ``evaluations.jsonl`` for the wall time at which the greedy validation win rate first
reached 0.95 (the goal: within 60 minutes).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from harness import Stopwatch, parser

from sb3_marlsec.envs import make_env
from sb3_marlsec.envs.smax_vector import SMAXVectorEnv


def random_valid(rng: np.random.Generator, mask: np.ndarray) -> np.ndarray:
    return np.argmax(np.where(mask == 1, rng.random(mask.shape), -1.0), axis=-1)


def single_env_rate(steps: int, rng: np.random.Generator) -> tuple[float, int]:
    env = make_env("smax_3m")
    _, infos = env.reset(seed=0)
    env.step({a: 4 for a in env.agents})  # compile
    episodes = 0
    with Stopwatch() as clock:
        for _ in range(steps):
            if not env.agents:
                _, infos = env.reset()
                episodes += 1
            env_actions = {a: int(random_valid(rng, infos[a]["action_mask"])) for a in env.agents}
            _, _, _, _, infos = env.step(env_actions)
    return steps / clock.seconds, episodes


def vector_env_rate(batch: int, steps: int, rng: np.random.Generator) -> tuple[float, int]:
    venv = SMAXVectorEnv(batch, seed=0)
    _, infos = venv.reset(seed=0)
    _, _, _, _, infos = venv.step(random_valid(rng, infos["action_mask"]))  # compile
    calls = max(steps // batch, 20)
    episodes = 0
    with Stopwatch() as clock:
        for _ in range(calls):
            _, _, _, _, infos = venv.step(random_valid(rng, infos["action_mask"]))
            episodes += int(infos["episode_done"].sum())
    return calls * batch / clock.seconds, episodes


def qmix_rate(steps: int) -> tuple[float, float]:
    import torch as th

    from sb3_marlsec.hyperparams import load_hyperparams
    from sb3_marlsec.marl.qmix import QMIX
    from sb3_marlsec.runs.team import RUN_KEYS

    th.set_num_threads(1)
    config = {k: v for k, v in load_hyperparams("qmix", "smax_3m").items() if k not in RUN_KEYS}
    algo = QMIX("smax_3m", seed=0, **config)
    algo.learn(2_000)  # compile, fill the buffer past learning_starts
    steps0, updates0 = algo.num_timesteps, algo.num_updates
    with Stopwatch() as clock:
        algo.learn(steps0 + steps)
    wall = clock.seconds
    return (algo.num_timesteps - steps0) / wall, (algo.num_updates - updates0) / wall


def time_to_goal(run: Path, goal: float = 0.95) -> str:
    records = [json.loads(line) for line in (run / "evaluations.jsonl").read_text().splitlines() if line]
    for record in records:
        if record["win_rate"] >= goal:
            return (
                f"{run}: greedy win rate {record['win_rate']:.3f} >= {goal} first at {record['timesteps']:,} "
                f"steps, {record['wall_time'] / 60:.1f} min"
            )
    best = max(records, key=lambda r: r["win_rate"])
    return (
        f"{run}: win rate {goal} not reached in {records[-1]['timesteps']:,} steps "
        f"({records[-1]['wall_time'] / 60:.1f} min); best {best['win_rate']:.3f} at {best['timesteps']:,}"
    )


def main() -> None:
    cli = parser(__doc__)
    cli.add_argument("--steps", type=int, default=2000, help="env steps per measurement")
    cli.add_argument("--batch-sizes", default="1,16,64,256")
    cli.add_argument("--qmix-steps", type=int, default=5000, help="QMIX training steps to time (0: skip)")
    cli.add_argument("--run", type=Path, help="a train-team --algo qmix run folder, for the time to 0.95")
    args = cli.parse_args()
    rng = np.random.default_rng(0)
    single, episodes = single_env_rate(args.steps, rng)
    print(f"single SMAXParallelEnv   {single:10.0f} env steps/s  ({episodes} episodes)")
    for batch in (int(b) for b in args.batch_sizes.split(",")):
        rate, episodes = vector_env_rate(batch, args.steps * 4, rng)
        print(
            f"SMAXVectorEnv B={batch:<4}   {rate:10.0f} env steps/s  ({episodes} episodes)   "
            f"batched/single {rate / single:6.1f}x"
        )
    if args.qmix_steps > 0:
        steps_per_s, updates_per_s = qmix_rate(args.qmix_steps)
        print(
            f"QMIX training (hyperparams/qmix.yml): {steps_per_s:,.0f} env steps/s, "
            f"{updates_per_s:.1f} updates/s"
        )
    if args.run is not None:
        print(time_to_goal(args.run))


if __name__ == "__main__":
    main()
