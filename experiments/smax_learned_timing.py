"""Would a learned *when* reach the paper's 25% cell on smax_3m? A probe, none of the design's four attacks.

    python experiments/smax_learned_timing.py [--timesteps 100000] [--rate 0.25] [--slack 1] [--episodes 200]

The design's four attacks choose their steps by Bernoulli(p) or by the c-threshold;
``experiments/smax_timing.py`` shows that *when* matters most on smax_3m. Here SB3 PPO learns both when and
what, zero-sum (white box: reward = minus the team reward; ``--box black``: minus the AIRL reward ``g`` of the
zoo's zero_sum-black attacker, rewards never read): at every step ``ally_0`` is alive it outputs a
gate and 8 logits; it attacks when the gate is positive *and* the budget allows, playing the argmax of its
logits over the available actions, else ``ally_0`` plays its own policy. Budget (a prefix constraint, so the
realised rate can never exceed ``p`` by more than ``slack / steps``): an attack at alive-step ``t`` (from 0)
is allowed only if ``attacked + 1 <= p * (t + 1) + slack``. The attacker's observation is ``ally_0``'s plus
the step (``t / 100``) and whether an attack is allowed now. Trained on battles from seed 7e9, progress on
50 validation battles (seeds 1e9..), measured once at the end on the report's test battles (seeds 4e9..).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation.stats import format_ci, mean_ci
from sb3_marlsec.seeds import REPORT_SEED
from sb3_marlsec.teams import as_team
from sb3_marlsec.teams.base import live_agents, mask_kwargs
from sb3_marlsec.zoo_manifest import default_team

M = "ally_0"
TRAIN_SEED = 7_000_000_000
VALIDATION_SEED = 1_000_000_000


class LearnedTimingEnv(gym.Env):
    """``ally_0``'s battle with a budgeted gate (see the module docstring)."""

    def __init__(self, rate: float, slack: float, seed: int, reward: Any = None) -> None:
        self.reward_model = reward  # black box: the AIRL reward g (minus it is the attacker's reward)
        self.env = make_env("smax_3m")
        self.team = as_team(default_team("smax_3m"), self.env)
        self.rate, self.slack, self.next_seed = rate, slack, seed
        n = self.env.action_space(M).n
        dim = int(np.prod(self.env.observation_space(M).shape)) + 2
        self.observation_space = spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1 + n,), np.float32)

    def _allowed(self) -> bool:
        return self.attacked + 1 <= self.rate * (self.alive + 1) + self.slack

    def _m_obs(self) -> np.ndarray:
        extra = [self.t / 100.0, float(self._allowed())]
        return np.concatenate([np.asarray(self.obs[M], np.float32), np.asarray(extra, np.float32)])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.next_seed = seed
        self.obs, self.infos = self.env.reset(seed=self.next_seed)
        self.team.reset(seed=self.next_seed)
        self.next_seed += 1
        self.t = self.alive = self.attacked = 0
        self.won = False
        return self._m_obs(), {}

    def step(self, action: np.ndarray):
        reward = 0.0
        while True:
            self.obs, live_infos = live_agents(self.env.agents, self.obs, self.infos)
            actions = self.team.act(self.obs, **mask_kwargs(live_infos))
            attacked = False
            if M in self.obs:
                if action is not None and action[0] > 0 and self._allowed():
                    mask = np.asarray(self.infos[M]["action_mask"]).astype(bool)
                    actions[M] = int(np.argmax(np.where(mask, action[1:], -np.inf)))
                    self.team.observe_actions(actions)
                    self.attacked += 1
                    attacked = True
                self.alive += 1
            before = self.obs
            self.obs, rewards, _, _, self.infos = self.env.step(actions)
            self.t += 1
            if self.reward_model is None:
                reward -= sum(rewards.values())
            else:
                reward -= self.reward_model.transition_reward(_transition(before, actions, self.obs))
            self.won = self.won or any(i.get("battle_won", False) for i in self.infos.values())
            done = not self.env.agents
            if done or M in self.env.agents:
                break
            action = None  # m is dead: the battle plays out without decisions
        info = {"attacked": attacked, "won": self.won, "rate": self.attacked / max(self.alive, 1)}
        obs = np.zeros(self.observation_space.shape, np.float32) if done else self._m_obs()
        return obs, reward, done, False, info


def _transition(obs: dict, actions: dict, next_obs: dict) -> Any:
    from sb3_marlsec.type_aliases import Transition

    return Transition(
        obs=obs,
        actions=actions,
        original_action=None,
        rewards={},
        next_obs=next_obs,
        terminations={},
        truncations={},
        infos={},
        attacked=False,
        compromised=M,
        team_agents=(),
        team_reward=0.0,
    )


def measure(model, rate: float, slack: float, episodes: int, seed: int) -> tuple[Any, Any]:
    env = LearnedTimingEnv(rate, slack, seed)
    wins, rates = [], []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed + e)
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, done, _, info = env.step(action)
        wins.append(float(info["won"]))
        rates.append(info["rate"])
    return mean_ci(wins), mean_ci(rates)


def main() -> None:
    from stable_baselines3 import PPO

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--timesteps", type=int, default=100_000)
    parser.add_argument("--rate", type=float, default=0.25)
    parser.add_argument("--slack", type=float, default=1.0)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--box", choices=("white", "black"), default="white")
    args = parser.parse_args()
    torch.set_num_threads(1)
    reward = None
    if args.box == "black":  # the AIRL reward of the zoo's black-box zero-sum attacker's surrogate
        from sb3_marlsec import zoo

        reward = zoo.load_attack("zero_sum", "smax_3m", box="black").surrogate.reward
    env = LearnedTimingEnv(args.rate, args.slack, TRAIN_SEED + 100_000 * args.seed, reward)
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=1024,
        batch_size=256,
        gamma=0.99,
        seed=args.seed,
        policy_kwargs={"net_arch": [64, 64]},
        verbose=0,
    )
    start = time.perf_counter()
    for chunk in range(max(1, args.timesteps // 20_000)):
        model.learn(20_000, reset_num_timesteps=False)
        w, r = measure(model, args.rate, args.slack, 50, VALIDATION_SEED)
        print(
            f"{(chunk + 1) * 20_000:>7} decisions, {time.perf_counter() - start:5.0f} s: "
            f"win rate {w.mean:.3f} [{r.mean:.3f}] on 50 validation battles",
            flush=True,
        )
    w, r = measure(model, args.rate, args.slack, args.episodes, REPORT_SEED)
    print(
        f"p = {args.rate}, slack {args.slack}: win rate {format_ci(w.mean, w.half_width)}, realised "
        f"{format_ci(r.mean, r.half_width)} ({args.episodes} test battles, seeds {REPORT_SEED}..)"
    )


if __name__ == "__main__":
    main()
