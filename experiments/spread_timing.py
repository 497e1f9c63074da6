"""When to attack on simple_spread_v3: the same replacement actions under different timings.

    python experiments/spread_timing.py [--episodes 200] [--rate 0.25] [--learn 20000] [--seed 0]

Against the zoo's MADDPG team (compromised ``agent_0``), each row fixes *what* ``m`` plays on an attacked
step and varies only *when*, at one attack budget ``p`` (default 25% of the 25 steps):

- what: ``least-likely`` (``argmin_a pi_m(a|s)`` as a one-hot movement vector, the replacement of the
  randomly- and strategically-timed attacks), or ``flee`` (full force directly away from the
  landmark nearest to ``m``; a scripted probe, not one of the four attacks);
- when: ``bernoulli`` (each step with probability ``p``, the randomly-timed attack), ``first`` (the first
  ``round(p * 25)`` steps of the episode) or ``last`` (the last ones): probes of how much the approach
  phase matters (the paper's Sec. 3.3 times attacks by Lin et al.'s c-function instead).

With ``--learn N``, a last row trains SB3 DDPG (``hyperparams/ddpg.yml``) for ``N`` decisions on
``G_m`` with the zero-sum objective and the ``first`` timing (``PrefixTiming``; white box) and plays its
deterministic action on those steps: a learned *what* for that *when*.

Measured on the report's test episodes (seeds 4e9..), occupied landmarks (the design's metric) and the
realised attack rate with 95% CIs; the clean row is the same episodes unattacked.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np
import torch

from sb3_marlsec import CompromisedAgentEnv
from sb3_marlsec.attacks import replacement
from sb3_marlsec.attacks.learned import RUN_KEYS
from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation.metrics import occupied_landmarks
from sb3_marlsec.evaluation.stats import mean_ci
from sb3_marlsec.hyperparams import load_hyperparams, make_action_noise
from sb3_marlsec.seeds import REPORT_SEED
from sb3_marlsec.teams import as_team
from sb3_marlsec.wrappers.timing import Timing
from sb3_marlsec.zoo_manifest import default_team

ENV, M, STEPS = "simple_spread_v3", "agent_0", 25
SPACE = make_env(ENV).action_space(M)

#: ``(step, rng) -> attack now?``
When = Callable[[int, np.random.Generator], bool]
#: ``(m's observation, m's action probabilities) -> m's replacement action``
What = Callable[[np.ndarray, np.ndarray], np.ndarray]


def least_likely(obs: np.ndarray, probs: np.ndarray) -> np.ndarray:
    """The randomly/strategically-timed attacks' replacement (``sb3_marlsec.attacks.replacement``)."""
    return replacement.least_likely(probs, SPACE)


def flee(obs: np.ndarray, probs: np.ndarray) -> np.ndarray:
    """Full force away from the nearest landmark (MPE action ``[no-op, -x, +x, -y, +y]``)."""
    landmarks = obs[4:10].reshape(3, 2)  # relative positions: vel(2), pos(2), landmarks(6), agents(4), comm
    away = -landmarks[np.argmin((landmarks**2).sum(axis=1))]
    scale = np.abs(away).max() + 1e-8
    action = np.zeros(5, dtype=np.float32)
    action[1 if away[0] < 0 else 2] = abs(away[0]) / scale
    action[3 if away[1] < 0 else 4] = abs(away[1]) / scale
    return action


class PrefixTiming(Timing):
    """Attack the first ``round(rate * 25)`` steps of every episode (a probe, not a timing of the design)."""

    name = "prefix"

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.step = 0

    def should_attack(self, obs, team_actions, action_masks=None) -> bool:
        self.step += 1
        return self.step <= round(self.rate * STEPS)


def learned_what(team, rate: float, timesteps: int, seed: int) -> What:
    """SB3 DDPG on ``G_m`` (zero-sum, white box) with :class:`PrefixTiming`; its action mapped onto MPE's."""
    from stable_baselines3 import DDPG

    env = CompromisedAgentEnv(
        make_env(ENV), team, compromised=M, objective="zero_sum", attack_rate=rate, timing=PrefixTiming(rate)
    )
    env.reset(seed=seed)
    config = load_hyperparams("ddpg", ENV)
    for key in RUN_KEYS:
        config.pop(key, None)
    noise = make_action_noise(config, int(env.action_space.shape[0]))
    model = DDPG(config.pop("policy"), env, action_noise=noise, seed=seed, **config).learn(timesteps)

    def what(obs: np.ndarray, probs: np.ndarray) -> np.ndarray:
        return env.to_env_action(model.predict(obs, deterministic=True)[0])

    return what


def play(team, when: When, what: What, n: int, seed: int) -> tuple[list[float], list[float]]:
    env = make_env(ENV)
    rng = np.random.default_rng(0)
    occupied, rates = [], []
    for e in range(n):
        obs, _ = env.reset(seed=seed + e)
        team.reset(seed=seed + e)
        step = attacked = 0
        total = 0.0
        while env.agents:
            actions = team.act(obs)
            if when(step, rng):
                actions[M] = what(obs[M], team.action_probs(obs)[M])
                attacked += 1
            obs, *_ = env.step(actions)
            total += occupied_landmarks(env)["occupied_landmarks"]
            step += 1
        occupied.append(total / step)
        rates.append(attacked / step)
    return occupied, rates


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--rate", type=float, default=0.25)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--learn", type=int, default=0, help="also train a DDPG zero-sum attacker (decisions)"
    )
    parser.add_argument("--seed", type=int, default=0, help="the learned attacker's seed")
    args = parser.parse_args()
    if not 0.0 < args.rate <= 1.0:
        raise SystemExit(f"--rate must be in (0, 1], got {args.rate}")
    torch.set_num_threads(args.threads)
    team, k = as_team(default_team(ENV)), round(args.rate * STEPS)
    timings: dict[str, When] = {
        "bernoulli": lambda step, rng: bool(rng.random() < args.rate),
        f"first {k}": lambda step, rng: step < k,
        f"last {k}": lambda step, rng: step >= STEPS - k,
    }
    print(
        f"{ENV}: team zoo:maddpg/{ENV}, compromised {M}, {args.episodes} test episodes, seeds {REPORT_SEED}.."
    )
    occupied, _ = play(team, lambda step, rng: False, least_likely, args.episodes, REPORT_SEED)
    print(f"{'clean':>28}  occupied landmarks {mean_ci(occupied)}")
    for what_name, what in (("least-likely", least_likely), ("flee", flee)):
        for when_name, when in timings.items():
            occupied, rates = play(team, when, what, args.episodes, REPORT_SEED)
            print(
                f"{what_name:>14} {when_name:>13}  occupied landmarks {mean_ci(occupied)}"
                f"  realised {np.mean(rates):.3f}",
                flush=True,
            )
    if args.learn:
        what = learned_what(team, args.rate, args.learn, args.seed)
        occupied, rates = play(team, timings[f"first {k}"], what, args.episodes, REPORT_SEED)
        print(
            f"{'DDPG zero-sum':>14} {f'first {k}':>13}  occupied landmarks {mean_ci(occupied)}"
            f"  realised {np.mean(rates):.3f}  ({args.learn} decisions, seed {args.seed})",
            flush=True,
        )


if __name__ == "__main__":
    main()
