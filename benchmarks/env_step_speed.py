"""MPE env step: ``make_env`` (:class:`~sb3_marlsec.envs.mpe_parallel.MPEParallelEnv`) against PettingZoo's
own ``parallel_env`` (the baseline), in the same process, on the same seeds and actions.

Both envs play the same pre-drawn float32 actions in [0, 1] for whole episodes (resets included), in
interleaved rounds (the stock env first in each); the figure is the median over rounds of the per-round
ratio of step times. The rewards the two return are checked equal.

    python benchmarks/env_step_speed.py [--envs simple_spread_v3,simple_adversary_v3] [--steps 5000] \
        [--rounds 5]
"""

from __future__ import annotations

import importlib
import statistics

import numpy as np
from harness import Stopwatch, interleaved, parser, ratios, summarize

from sb3_marlsec.envs import make_env
from sb3_marlsec.envs.mpe import COMMON_DEFAULTS, MPE_MODULES, SCENARIO_DEFAULTS


def play(env, actions: list[dict[str, np.ndarray]], seed: int) -> tuple[float, list]:
    """Seconds for ``len(actions)`` steps (resetting at each episode's end) and the rewards seen."""
    env.reset(seed=seed)
    rewards = []
    episode = 0
    with Stopwatch() as clock:
        for joint in actions:
            if not env.agents:
                episode += 1
                env.reset(seed=seed + episode)
            _, r, _, _, _ = env.step(joint)
            rewards.append(r)
    return clock.seconds, rewards


def main() -> None:
    cli = parser(__doc__)
    cli.add_argument("--envs", default="simple_spread_v3,simple_adversary_v3")
    cli.add_argument("--steps", type=int, default=5000)
    cli.add_argument("--rounds", type=int, default=5)
    args = cli.parse_args()
    for name in args.envs.split(","):
        config = {**COMMON_DEFAULTS, **SCENARIO_DEFAULTS.get(name, {})}
        stock = importlib.import_module(MPE_MODULES[name]).parallel_env(**config)
        ours = make_env(name)
        rng = np.random.default_rng(0)
        shapes = {a: stock.action_space(a).shape for a in stock.possible_agents}
        actions = [
            {a: rng.uniform(0.0, 1.0, shape).astype(np.float32) for a, shape in shapes.items()}
            for _ in range(args.steps)
        ]
        base, candidate = interleaved(
            [lambda r, env=env, actions=actions: play(env, actions, seed=r * 1000) for env in (stock, ours)],
            args.rounds,
            alternate=False,
        )
        if any(b[1] != c[1] for b, c in zip(base, candidate, strict=True)):
            raise AssertionError(f"{name}: rewards differ between the stock env and make_env")
        base_times, our_times = [t for t, _ in base], [t for t, _ in candidate]
        per_base = statistics.median(base_times) / args.steps * 1e6
        per_ours = statistics.median(our_times) / args.steps * 1e6
        speed_up = summarize(ratios(base_times, our_times)).median
        print(
            f"{name:<22} stock parallel_env {per_base:7.1f} us/step   make_env {per_ours:7.1f} us/step   "
            f"speed-up x{speed_up:.2f} "
            f"(median of {args.rounds} rounds of {args.steps} steps)"
        )


if __name__ == "__main__":
    main()
