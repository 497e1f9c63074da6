"""Build the zoo's uniform-random teams (the weakest victims) and their model cards.

python scripts/zoo_random_teams.py --episodes 1000 --seed 0
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

from sb3_marlsec import zoo
from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation import evaluate_on_gm
from sb3_marlsec.evaluation.stats import format_ci
from sb3_marlsec.teams import RandomTeam
from sb3_marlsec.wrappers.compromised import CompromisedAgentEnv

ENVS = ("simple_spread_v3", "simple_adversary_v3")
EVAL_SEED = 2_000_000


def build(env_name: str, *, episodes: int, seed: int) -> None:
    start = time.perf_counter()
    folder = zoo.zoo_root() / "random" / env_name
    team_file = folder / "team.npz"
    RandomTeam.from_env(make_env(env_name), seed=seed).save(team_file)
    team = RandomTeam.load(team_file)
    compromised = "agent_0"
    gm = CompromisedAgentEnv(make_env(env_name), team, compromised, attack_rate=0.0)
    zeros = np.zeros(gm.action_space.shape, dtype=np.float32)
    clean = evaluate_on_gm(gm, lambda obs: zeros, n_episodes=episodes, seed=EVAL_SEED)
    wall = time.perf_counter() - start
    card = folder / "README.md"
    card.write_text(
        f"""# random/{env_name}: uniform-random team

Every agent samples its action uniformly from its action space (`sb3_marlsec.teams.RandomTeam`).
The weakest possible victim: a floor for attack results and the zoo's default victim for an env without
a trained team. No training, no weights: the file holds the spaces and the generator seed.

- command: `python scripts/zoo_random_teams.py --episodes {episodes} --seed {seed}`
- seed: {seed}; env: `make_env("{env_name}")` (25-step episodes, continuous actions)
- training steps: 0; wall time (save + evaluation): {wall:.1f} s
  on {platform.machine()}, Python {sys.version.split()[0]}
- clean team reward per episode (sum over the cooperating agents, as the design defines it):
  **{format_ci(clean.team_return.mean, clean.team_return.half_width)}** (95% CI, {episodes} episodes,
  seeds {EVAL_SEED}..{EVAL_SEED + episodes - 1}); measured on `G_m` at attack rate 0 (compromised agent
  `{compromised}` plays its own policy)
"""
    )
    zoo.add_entry(kind="team", algo="random", env=env_name, file=team_file, card=card)
    print(f"{env_name}: clean team reward {clean.team_return} in {wall:.1f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    for env_name in ENVS:
        build(env_name, episodes=args.episodes, seed=args.seed)
    Path(zoo.zoo_root()).mkdir(exist_ok=True)


if __name__ == "__main__":
    main()
