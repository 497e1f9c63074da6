"""smax_3m env steps per second: the PettingZoo adapter (one battle) against SMAXVectorEnv (B battles per
jitted call), random available actions, in the same process. Compilation is excluded (one warm-up call).

python benchmarks/smax_speed.py [--steps 2000] [--batch-sizes 1,16,64,256]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sb3_marlsec.envs import make_env
from sb3_marlsec.envs.smax_vector import SMAXVectorEnv


def random_valid(rng: np.random.Generator, mask: np.ndarray) -> np.ndarray:
    return np.argmax(np.where(mask == 1, rng.random(mask.shape), -1.0), axis=-1)


def single_env_rate(steps: int, rng: np.random.Generator) -> tuple[float, int]:
    env = make_env("smax_3m")
    _, infos = env.reset(seed=0)
    env.step({a: 4 for a in env.agents})  # compile
    episodes = 0
    start = time.perf_counter()
    for _ in range(steps):
        if not env.agents:
            _, infos = env.reset()
            episodes += 1
        env_actions = {a: int(random_valid(rng, infos[a]["action_mask"])) for a in env.agents}
        _, _, _, _, infos = env.step(env_actions)
    return steps / (time.perf_counter() - start), episodes


def vector_env_rate(batch: int, steps: int, rng: np.random.Generator) -> tuple[float, int]:
    venv = SMAXVectorEnv(batch, seed=0)
    _, infos = venv.reset(seed=0)
    _, _, _, _, infos = venv.step(random_valid(rng, infos["action_mask"]))  # compile
    calls = max(steps // batch, 20)
    episodes = 0
    start = time.perf_counter()
    for _ in range(calls):
        _, _, _, _, infos = venv.step(random_valid(rng, infos["action_mask"]))
        episodes += int(infos["episode_done"].sum())
    return calls * batch / (time.perf_counter() - start), episodes


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=2000, help="env steps per measurement")
    parser.add_argument("--batch-sizes", default="1,16,64,256")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    single, episodes = single_env_rate(args.steps, rng)
    print(f"single SMAXParallelEnv   {single:10.0f} env steps/s  ({episodes} episodes)")
    for batch in (int(b) for b in args.batch_sizes.split(",")):
        rate, episodes = vector_env_rate(batch, args.steps * 4, rng)
        print(
            f"SMAXVectorEnv B={batch:<4}   {rate:10.0f} env steps/s  ({episodes} episodes)   "
            f"batched/single {rate / single:6.1f}x"
        )


if __name__ == "__main__":
    main()
