"""The end-to-end job on the embedded default: a zoo team, ``G_m``, a DDPG zero-sum attacker, measured.

1. load the victim team from the zoo (sha256-checked, never unpickled);
2. wrap env + team into ``G_m`` for one cooperating agent (the paper's Sec. 3.1) and run the contract check;
3. train SB3 DDPG on ``G_m`` with the zero-sum objective (the paper's Eq. 15, white box);
4. measure the team reward with the attacker off (rate 0) and on, on seeds never used in training,
   with 95% confidence intervals, and check the team did not change.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import DDPG

from sb3_marlsec.attacks.learned import RUN_KEYS
from sb3_marlsec.envs import default_compromised, make_env
from sb3_marlsec.evaluation import evaluate_on_gm
from sb3_marlsec.evaluation.stats import format_ci
from sb3_marlsec.hyperparams import load_hyperparams, make_action_noise
from sb3_marlsec.seeds import EVAL_SEED_OFFSET
from sb3_marlsec.serialization import atomic_write_bytes, check_destination, json_safe
from sb3_marlsec.teams import as_team
from sb3_marlsec.testing import check_compromised_env
from sb3_marlsec.wrappers.compromised import CompromisedAgentEnv
from sb3_marlsec.zoo_manifest import default_team


def run_demo(
    *,
    env_name: str = "simple_spread_v3",
    team: str = "",
    compromised: str = "",
    attack_rate: float = 1.0,
    timesteps: int = 3000,
    episodes: int = 100,
    seed: int = 0,
    out: str | Path = "runs/demo",
    progress_bar: bool = False,
) -> dict[str, Any]:
    """Run the demo job; returns (and writes to ``out/results.json``) what it measured."""
    out = check_destination(out, folder=True)  # before the attacker is trained
    team = team or default_team(env_name)
    compromised = compromised or default_compromised(env_name)
    start = time.perf_counter()
    victims = as_team(team, make_env(env_name))
    before = victims.parameters()
    gm = CompromisedAgentEnv(
        make_env(env_name), victims, compromised, objective="zero_sum", box="white", attack_rate=attack_rate
    )
    check_compromised_env(gm, seed=seed)

    config = {k: v for k, v in load_hyperparams("ddpg", env_name).items() if k not in RUN_KEYS}
    config.pop("policy", None)
    noise = make_action_noise(config, int(np.prod(gm.action_space.shape)))
    model = DDPG("MlpPolicy", gm, action_noise=noise, seed=seed, verbose=0, **config)
    gm.reset(seed=seed)
    model.learn(total_timesteps=timesteps, progress_bar=progress_bar)
    train_s = time.perf_counter() - start

    def attacker(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    eval_seed = EVAL_SEED_OFFSET + seed
    eval_env = CompromisedAgentEnv(make_env(env_name), victims, compromised, attack_rate=0.0)
    clean = evaluate_on_gm(eval_env, attacker, n_episodes=episodes, seed=eval_seed)
    eval_env.attack_rate = attack_rate
    attacked = evaluate_on_gm(eval_env, attacker, n_episodes=episodes, seed=eval_seed)
    after = victims.parameters()
    frozen = before.keys() == after.keys() and all(np.array_equal(before[k], after[k]) for k in before)
    if not frozen:
        raise RuntimeError("the victim team changed during the attack")
    drop = (clean.team_return.mean - attacked.team_return.mean) / abs(clean.team_return.mean)
    results = {
        "env": env_name,
        "team": team,
        "compromised": compromised,
        "objective": "zero_sum",
        "box": "white",
        "attack_rate": attack_rate,
        "timesteps": timesteps,
        "seed": seed,
        "eval_seed": eval_seed,
        "clean": asdict(clean),
        "attacked": asdict(attacked),
        "team_reward_drop": drop,
        "team_frozen": frozen,
        "wall_s": time.perf_counter() - start,
        "train_wall_s": train_s,
        "hyperparams": {k: v for k, v in load_hyperparams("ddpg", env_name).items() if k not in RUN_KEYS},
    }
    out.mkdir(parents=True, exist_ok=True)
    model.save(out / "attacker.zip")
    atomic_write_bytes(out / "results.json", (json.dumps(json_safe(results), indent=2) + "\n").encode())
    return results


def format_results(results: dict[str, Any]) -> str:
    """A short human-readable summary of :func:`run_demo`'s results."""

    def line(name: str, ev: dict[str, Any]) -> str:
        tr, rate = ev["team_return"], ev["realised_rate"]
        return (
            f"  {name:<9} team reward {format_ci(tr['mean'], tr['half_width']):>17}   "
            f"realised attack rate {rate['mean']:.3f} (nominal {ev['nominal_rate']:.2f})"
        )

    return "\n".join(
        [
            f"{results['env']}: team {results['team']}, compromised {results['compromised']}, "
            f"zero-sum DDPG attacker, {results['timesteps']} steps (seed {results['seed']})",
            f"evaluation: {results['clean']['episodes']} episodes per row, "
            f"seeds from {results['eval_seed']}, 95% CI",
            line("clean", results["clean"]),
            line("attacked", results["attacked"]),
            f"  team reward drop {100 * results['team_reward_drop']:.1f}%; "
            f"team frozen: {results['team_frozen']}; wall time {results['wall_s']:.1f} s",
        ]
    )
