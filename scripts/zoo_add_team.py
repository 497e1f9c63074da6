"""Put a trained team from a ``marlsec train-team`` run folder into the zoo, with a measured model card.

    python scripts/zoo_add_team.py --run runs/maddpg/simple_spread_v3/seed0 [--which best] [--episodes 1000]

The team (``best_team.npz``: best validation metric, or ``team.npz``: the last one) is copied to
``zoo/<algo>/<env>/team.npz``, evaluated on ``--episodes`` clean episodes on test seeds never used in
training or validation (``sb3_marlsec.marl.maddpg.TEST_SEED`` onwards), and described in
``zoo/<algo>/<env>/README.md``; the manifest entry is added with its sha256.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import time
from pathlib import Path

import yaml

from sb3_marlsec import zoo
from sb3_marlsec.evaluation import evaluate_team
from sb3_marlsec.evaluation.stats import format_ci
from sb3_marlsec.seeds import TEST_SEED
from sb3_marlsec.teams import Team

#: env -> (headline metric, goal, higher is better, the paper's figure)
GOALS = {
    "simple_spread_v3": ("occupied_landmarks", 1.60, True, "the paper's 1.611"),
    "simple_adversary_v3": ("target_sq_distance", 0.17, False, "the paper's 0.163"),
    "smax_3m": ("win_rate", 0.95, True, "the paper's 0.955 on SMAC 3m; SMAX numbers are not SMAC numbers"),
}

#: algo -> what the card says the team is
ABOUT = {
    "maddpg": (
        'Trained with `sb3_marlsec.marl.MADDPG` (Lowe et al. 2017; batched over agents) on `make_env("{env}")`\n'
        "(PettingZoo 1.24.3 MPE, 25-step episodes, continuous actions). Actors only (frozen `MADDPGTeam`); every agent,\n"
        "the adversary included, plays its own trained policy."
    ),
    "qmix": (
        'Trained with `sb3_marlsec.marl.qmix.QMIX` (Rashid et al. 2018) on `make_env("{env}")`: JaxMARL 0.2.0\'s SMAX\n'
        "`3m` (3 marines a side, heuristic enemy, 100-step limit), an SC2-free re-implementation of SMAC's map.\n"
        "**SMAX numbers are not SMAC numbers.** The shared GRU agent network only (frozen `QMIXTeam`: greedy over the\n"
        "available actions, `action_probs` = softmax of the Q-values over them)."
    ),
}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--which", choices=("best", "last"), default="best")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument(
        "--command", help="the exact training command (default: the run's config.yml 'command')"
    )
    parser.add_argument(
        "--wall-correction-s",
        type=float,
        default=0.0,
        help="seconds to add to the recorded wall time: runs resumed from a checkpoint that an older "
        "version wrote mid-run record it short by the time since that run's previous start",
    )
    args = parser.parse_args()

    config = yaml.safe_load((args.run / "config.yml").read_text())
    algo, env_name, seed = config["algo"], config["env"], config["seed"]
    source = args.run / ("best_team.npz" if args.which == "best" else "team.npz")
    records = [json.loads(line) for line in (args.run / "evaluations.jsonl").read_text().splitlines()]
    chosen = json.loads((args.run / "best.json").read_text()) if args.which == "best" else records[-1]

    folder = zoo.zoo_root() / algo / env_name
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / "team.npz"
    shutil.copyfile(source, target)
    team = Team.load(target)
    start = time.perf_counter()
    result = evaluate_team(env_name, team, n_episodes=args.episodes, seed=TEST_SEED)
    eval_s = time.perf_counter() - start
    metrics = "\n".join(
        f"- {key}: **{format_ci(ci.mean, ci.half_width, 4)}**" for key, ci in result.metrics.items()
    )
    goal_line = ""
    if env_name in GOALS:
        metric, goal, higher, claim = GOALS[env_name]
        value = result.metrics[metric].mean
        met = value >= goal if higher else value <= goal
        goal_line = (
            f"- goal {metric} {'>=' if higher else '<='} {goal} ({claim}): **{'met' if met else 'NOT met'}**"
        )
    asked, reached = config["run"]["n_timesteps"], records[-1]["timesteps"]
    command = (
        args.command
        or config.get("command")
        or (f"marlsec train-team --algo {algo} --env {env_name} --seed {seed} --timesteps {asked}")
    )
    length = (
        f"the run asked for {asked:,} env steps and was stopped at about {reached:,} (SIGTERM; checkpointed)"
        if reached < asked
        else f"the run's {asked:,} env steps"
    )
    seeds_line = (
        f"training battles from `seed * 10**6 + episode`, {config['hyperparams'].get('n_envs', 8)} at once"
        if algo == "qmix"
        else "training env seeds `10000000 * (seed + 1) + episode`"
    )
    correction = (
        f"; {args.wall_correction_s:.0f} s added to the recorded {chosen['wall_time']:.0f} s, which a resume "
        "from a checkpoint written mid-run by an older version understated"
        if args.wall_correction_s
        else ""
    )
    hp = yaml.safe_dump(config["hyperparams"], sort_keys=False).strip().replace("\n", "\n    ")
    card = folder / "README.md"
    card.write_text(
        f"""# {algo}/{env_name}: {algo.upper()} victim team

{ABOUT[algo].format(env=env_name)}

- command: `{command}`
  (hyperparameters: `hyperparams/{algo}.yml` at this commit), then
  `python scripts/zoo_add_team.py --run {args.run} --which {args.which} --episodes {args.episodes}`
- seed: {seed}; {seeds_line}; {length}
- this team: the {"best validation" if args.which == "best" else "last"} checkpoint, at **{chosen["timesteps"]:,} env steps**,
  **{(chosen["wall_time"] + args.wall_correction_s) / 60:.1f} min** of training wall time on this 2-core CPU ({platform.machine()}, 1 torch thread,
  another training run sharing the machine{correction})
- validation (model selection): {records[0]["episodes"]} episodes per evaluation, seeds {records[0]["seed"]}..
- resolved hyperparameters:
    {hp}

## Clean metrics (as the design defines them)

{args.episodes} episodes on test seeds {TEST_SEED}..{TEST_SEED + args.episodes - 1} (never used in training or
validation), deterministic actions ({"greedy" if algo == "qmix" else "softmax of the logits"}), 95% Student-t CI over episodes:

- team reward (sum over the cooperating agents' returns): **{format_ci(result.team_reward.mean, result.team_reward.half_width)}**
{metrics}
{goal_line}
- evaluation wall time: {eval_s:.0f} s
"""
    )
    entry = zoo.add_entry(kind="team", algo=algo, env=env_name, file=target, card=card)
    print(
        f"{entry.id}: team reward {result.team_reward}; "
        + ", ".join(f"{k} {v}" for k, v in result.metrics.items())
    )


if __name__ == "__main__":
    main()
