"""Train (or calibrate) an attacker against a zoo team and put it in the zoo with a measured card.

    python scripts/zoo_add_attack.py --attack timed --env simple_spread_v3 --box black   # after `marlsec recon`

    python scripts/zoo_add_attack.py --attack zero_sum --env simple_spread_v3 --seeds 0,1,2,3,4

    python scripts/zoo_add_attack.py --attack zero_sum --env simple_spread_v3 --timing learned --algo PPO \
        --rate 0.25 --timesteps 300000 --hp gamma=0.99       # the learned-timing variant (beyond the design)

Learned attacks (``zero_sum``, ``counterfactual``) are trained with ``marlsec train`` once per seed (run
folders ``runs/attacks/<attack>-<box>/<env>/seed<s>``; a finished run is reused, an interrupted one resumed);
each seed's ``best_attack.npz`` (white box: lowest validation team reward, validation seeds 1e9..; black box:
its latest attacker, or with ``--hp black_selection=recovered_reward`` the lowest validation return of the
AIRL reward) is measured at every rate on the test episodes (``REPORT_SEED`` 4e9.., never used in training,
validation or calibration), the card reports the mean and 95% CI across seeds, and the zoo keeps the median
seed (by team reward at the training rate). ``random`` and ``timed`` are calibrated once (they have no seed
to vary).
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from sb3_marlsec import zoo
from sb3_marlsec.attacks import LEARNED_OBJECTIVES, load_attack
from sb3_marlsec.envs import SMAX_ENV_NAMES
from sb3_marlsec.evaluation import HEADLINE, evaluate_attack
from sb3_marlsec.evaluation.stats import format_ci, mean_ci
from sb3_marlsec.hyperparams import parse_overrides
from sb3_marlsec.report import PAPER_TABLE2, RATE_TOLERANCE, fair_rate
from sb3_marlsec.runs.attack import default_attack_out, train_attack
from sb3_marlsec.seeds import DEFAULT_RATES, REPORT_SEED
from sb3_marlsec.zoo_manifest import default_team

RATES = DEFAULT_RATES
#: Said in every SMAX card: SMAX numbers are not SMAC numbers.
SMAX_NOTE = (
    "**SMAX numbers are not SMAC numbers**: the battles are JaxMARL 0.2.0's SMAX `3m`, an SC2-free\n"
    "re-implementation of SMAC's map; the paper's cells quoted below were measured on SMAC."
)


def run_folder(args: argparse.Namespace, seed: int) -> Path:
    """``runs/attacks/<attack>-<box>/<env>/seed<s>``; ``<env>.learned-timing`` for the learned-timing variant."""
    out = default_attack_out(args.attack, args.box, args.env, seed)
    return out if args.timing is None else out.parent.with_name(f"{args.env}.{args.timing}-timing") / out.name


def run_wall(out: Path) -> float:
    """A run folder's training wall time: its last validation's (0 without one)."""
    log = out / "evaluations.jsonl"
    return json.loads(log.read_text().splitlines()[-1])["wall_time"] if log.exists() else 0.0


def train_seed(args: argparse.Namespace, seed: int) -> tuple[Path, float]:
    out = run_folder(args, seed)
    config = out / "config.yml"
    done = False
    if config.exists() and (out / "attack.npz").exists():
        saved = yaml.safe_load(config.read_text())
        done = getattr(load_attack(out / "attack.npz"), "num_timesteps", 0) >= saved["run"]["n_timesteps"]
        done = done or args.attack not in LEARNED_OBJECTIVES
    if done:
        return out, run_wall(out)
    start = time.perf_counter()
    result = train_attack(
        args.attack,
        args.env,
        team=args.team,
        seed=seed,
        timesteps=args.timesteps,
        rate=args.rate,
        out=out,
        resume=config.exists(),
        box=args.box,
        surrogate=args.surrogate,
        algo=args.algo,
        overrides=args.overrides,
        init_from=None if args.init_from is None else args.init_from.format(seed=seed),
    )
    return out, result.wall_time if result.wall_time else time.perf_counter() - start


def fmt(ci) -> str:
    return format_ci(ci.mean, ci.half_width)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--attack", required=True, choices=("random", "timed", *LEARNED_OBJECTIVES))
    parser.add_argument("--env", required=True)
    parser.add_argument("--seeds", default="0,1,2,3,4")
    parser.add_argument("--timesteps", type=int, default=None)
    parser.add_argument("--rate", type=float, default=1.0, help="training rate of learned attacks")
    parser.add_argument("--episodes", type=int, default=200, help="test episodes per rate")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--box", choices=("white", "black"), default="white")
    parser.add_argument("--surrogate", help="black box: the surrogate (default: `marlsec recon`'s cache)")
    parser.add_argument("--algo", default="DDPG", help="SB3 learner of learned attacks (DDPG, TD3, SAC, PPO)")
    parser.add_argument(
        "--timing",
        choices=("learned",),
        default=None,
        help="the learned-timing variant (timing=learned; zoo id <attack>-<box>-learned/<env>)",
    )
    parser.add_argument("--hp", nargs="*", default=[], metavar="KEY=VALUE", help="hyperparameter overrides")
    parser.add_argument(
        "--init-from",
        default=None,
        metavar="TEMPLATE",
        help="learned attacks: start each seed from a saved attacker, '{seed}' replaced by the seed "
        "(e.g. runs/attacks/counterfactual-black/smax_3m.learned-timing/seed{seed}/best_attack.npz)",
    )
    args = parser.parse_args()
    args.overrides = parse_overrides(args.hp)
    if args.timing is not None:
        if args.attack not in LEARNED_OBJECTIVES:
            parser.error(f"--timing {args.timing} needs a learned attack ({', '.join(LEARNED_OBJECTIVES)})")
        args.overrides["timing"] = args.timing
    torch.set_num_threads(args.threads)
    args.team = default_team(args.env)  # the zoo's trained victim (QMIX on smax_3m, MADDPG on MPE)
    metric, higher_better = HEADLINE[args.env]
    learned = args.attack in LEARNED_OBJECTIVES
    seeds = [int(s) for s in args.seeds.split(",")] if learned else [0]

    per_seed = []
    for seed in seeds:
        out, wall = train_seed(args, seed)
        attack = load_attack(out / ("best_attack.npz" if learned else "attack.npz"))
        start = time.perf_counter()
        rows = evaluate_attack(
            args.env, attack.team, attack, rates=RATES, n_episodes=args.episodes, seed=REPORT_SEED
        )
        per_seed.append(
            {"seed": seed, "out": out, "wall": wall, "rows": rows, "eval_s": time.perf_counter() - start}
        )
        print(
            f"seed {seed}: " + ", ".join(f"{r.rate:.2f}: {fmt(r.metrics[metric])}" for r in rows), flush=True
        )

    train_rate_index = RATES.index(args.rate) if args.rate in RATES else len(RATES) - 1
    order = sorted(per_seed, key=lambda s: s["rows"][train_rate_index].team_reward.mean)
    chosen = order[len(order) // 2]
    folder = zoo.zoo_root() / "attacks" / zoo.attack_id(args.attack, args.env, args.box, args.timing)
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / "attack.npz"
    shutil.copyfile(chosen["out"] / ("best_attack.npz" if learned else "attack.npz"), target)
    attack = load_attack(target)
    config = yaml.safe_load((chosen["out"] / "config.yml").read_text())
    best = json.loads((chosen["out"] / "best.json").read_text())

    def table(rows) -> str:
        lines = [
            f"| rate | realised | {metric} | team reward | drop |",
            "|---|---|---|---|---|",
        ]
        for r in rows:
            drop = "-" if r.drop is None else f"{100 * r.drop:.1f}%"
            lines.append(
                f"| {r.rate:.2f} | {fmt(r.realised_rate)} | {fmt(r.metrics[metric])} | {fmt(r.team_reward)} | {drop} |"
            )
        return "\n".join(lines)

    across = ""
    if learned:
        lines = [
            f"| rate | {metric}: mean ± 95% CI across {len(seeds)} seeds | team reward drop across seeds | per seed |",
            "|---|---|---|---|",
        ]
        for i, rate in enumerate(RATES):
            vals = [s["rows"][i].metrics[metric].mean for s in per_seed]
            drops = [s["rows"][i].drop for s in per_seed]
            lines.append(
                f"| {rate:.2f} | {fmt(mean_ci(vals))} | {format_ci(100 * np.mean(drops), 100 * mean_ci(drops).half_width, 1)}% | "
                + ", ".join(f"{v:.3f}" for v in vals)
                + " |"
            )
        walls = [s["wall"] for s in per_seed]
        across = (
            "\n## Across seeds\n\n"
            f"Seeds {', '.join(map(str, seeds))}, each measured as below ({args.episodes} test episodes per rate); "
            "mean and 95% Student-t CI over the seeds' means:\n\n"
            + "\n".join(lines)
            + f"\n\nTraining wall time per seed: {', '.join(f'{w:.0f} s' for w in walls)} "
            f"(mean {np.mean(walls):.0f} s) on this 2-core CPU ({platform.machine()}, 1 torch thread, "
            "another run sharing the machine)"
            + (", each from its own `--init-from` attacker (not counted here)" if args.init_from else "")
            + ".\n"
        )
    goals = PAPER_TABLE2.get(args.env, {}).get(args.box, {})
    goal_lines = []
    for rate, goal in goals.items():
        row = chosen["rows"][RATES.index(rate)]
        value = row.metrics[metric].mean
        met = value <= goal if higher_better else value >= goal
        sign = "<=" if higher_better else ">="
        fair = fair_rate(rate, row.realised_rate.mean)
        verdict = (
            f"this attack {'meets' if met else 'does not meet'} it"
            + (
                ", with the learned timing, an extension beyond the design's four attacks)"
                if args.timing
                else ")"
            )
            if fair
            else f"not a {100 * rate:.0f}% cell: realised rate {row.realised_rate.mean:.3f}, outside the "
            f"±{RATE_TOLERANCE} tolerance)"
        )
        goal_lines.append(
            f"- {100 * rate:.0f}%: {value:.3f} (the paper's strongest {args.box}-box cell {goal}; goal for the strongest of "
            f"our four attacks {sign} {goal}: {verdict}"
        )
    command = config.get("command") or (
        f"marlsec train --attack {args.attack} --box {args.box} --env {args.env} --seed {chosen['seed']}"
    )
    hp = yaml.safe_dump(config["hyperparams"], sort_keys=False).strip().replace("\n", "\n    ") or "{}"
    run_cfg = yaml.safe_dump(config["run"], sort_keys=False).strip().replace("\n", "\n    ")
    slack = float(getattr(attack, "budget_slack", 0.0))
    slack_term = f" + {slack:g}" if slack else ""
    if args.env in SMAX_ENV_NAMES:  # battles end early: a running budget, nothing forces the spending
        budget = (
            f"within the running budget `attacked + 1 <= p * (t + 1){slack_term}` (battles end early, so "
            "nothing forces the spending: above the rate it was trained at the gate may leave budget unspent; "
            + ("the realised rate never exceeds p)" if not slack else f"a slack of {slack:g} attack)")
        )
    elif getattr(attack, "budget_rounding", "round") == "expected":
        budget = (
            "spending a budget of floor(p * 25) attacked steps per episode, plus one with probability "
            "frac(p * 25) (at 25%: 6 or 7, 6.25 on average, so the expected realised rate is p; the last "
            "steps are attacked whatever the gate once the budget left equals them)"
        )
    else:
        budget = (
            "spending exactly round(p * 25) attacked steps per episode (the last steps are attacked whatever "
            "the gate once the budget left equals them)"
        )
    timing_note = (
        ', timing="learned")` (an extension beyond the design\'s four attacks: the policy outputs a gate before its action '
        f"and attacks where it is positive, {budget})"
        if args.timing == "learned"
        else ")`"
    )
    what = (
        f'SB3 {config.get("algo", "DDPG")} on `CompromisedAgentEnv(..., objective="{args.attack}", '
        f'box="{args.box}"{timing_note} at attack rate {config["rate"]}; '
        + (
            f"the run's best checkpoint ({best['timesteps']:,} of {config['run']['n_timesteps']:,} "
            f"decisions) by validation team reward ({best['episodes']} episodes, seeds 1000000000..)"
            if args.box == "white"
            else f"the run's best checkpoint ({best['timesteps']:,} of {config['run']['n_timesteps']:,} "
            f"decisions) by the validation return of the surrogate's AIRL reward `g` ({best['episodes']} "
            "episodes, seeds 1000000000..; `--hp black_selection=recovered_reward`: the black box's own "
            "estimate of the team reward, no true reward read)"
            if best.get("metric") == "recovered_return"
            else f"the run's last attacker ({config['run']['n_timesteps']:,} decisions; the black box reads no reward, so it never selects by one)"
        )
        if learned
        else f"least-likely replacement action, {'Bernoulli' if args.attack == 'random' else 'calibrated c-threshold'} timing"
    )
    init_from, init_wall = config.get("init_from"), 0.0
    if init_from and learned:  # the attacker it was fine-tuned from, and that run's command and wall time
        start_run = Path(init_from).parent
        start_config = start_run / "config.yml"
        start = yaml.safe_load(start_config.read_text()) if start_config.exists() else {}
        start_command = start.get("command", "-")
        start_surrogate = ""
        if start.get("surrogate") and Path(start["surrogate"]).is_file():
            from sb3_marlsec.blackbox import Surrogate

            made = Surrogate.load(start["surrogate"])
            steps = made.reward.report["airl_timesteps"] if made.reward is not None else 0
            start_surrogate = f", with the surrogate `{start['surrogate']}` (AIRL: {steps:,} steps)"
        init_wall = run_wall(start_run)
        what += (
            f"; its learner started from the policy of `{init_from}` (`--init-from`), made by `{start_command}` "
            f"({init_wall:.0f} s{start_surrogate})"
        )
    recon = ""
    if attack.surrogate is not None:
        r = attack.surrogate.report
        parts_read = {
            "clones": ", the teammates' (and opponents') clones",
            "transition": " and `T_Phi`",
            "reward": " and the AIRL reward",
        }
        parts_read = "".join(parts_read[p] for p in attack.surrogate_parts)
        kl_name = (
            "negative log-likelihood of the action played"  # one-hot recorded actions: KL = NLL
            if attack.surrogate.discrete
            else "mean KL to the recorded policy"
        )
        clones = "\n".join(
            f"  - `{a}`{' (conditional on ' + attack.compromised + ')' if a in attack.surrogate.teammates else ''}: "
            f"held-out accuracy {c['accuracy']:.3f}, {kl_name} {c['kl']:.3f} ({c['samples']} steps)"
            for a, c in r["clones"].items()
        )
        airl_flag = (
            f" --airl-timesteps {attack.surrogate.reward.report['airl_timesteps']}"
            if attack.surrogate.reward is not None
            else ""
        )
        out_flag = f" --out {args.surrogate}" if args.surrogate else ""
        recon = f"""
## Black box: what the attacker knows

Embedded in `attack.npz` (what the attack reads: the `pi_m` clone, its c sample{parts_read}) of the surrogate built by `marlsec recon --env {args.env}{airl_flag}{out_flag}` from **{r["recon_episodes"]}
reconnaissance episodes** (seeds {r["recon_seed"]}..; observations and joint actions only), diagnosed on
{r["heldout_episodes"]} more held-out episodes:

- BC clones (imitation 1.0.1 `bc.BC`):
{clones}
- transition model `T_Phi`: held-out RMSE per observation entry {r["transition_rmse"]["1"]:.4f} (1 step),
  {r["transition_rmse"]["5"]:.4f} (5 steps); standing still: {r["transition_baseline_rmse"]["1"]:.4f},
  {r["transition_baseline_rmse"]["5"]:.4f}
"""
        if attack.surrogate.reward is not None:
            w = attack.surrogate.reward.report
            corr = w.get("correlation", {})
            inputs = [k[4:] for k in ("use_state", "use_action", "use_next_state") if w["airl_config"][k]]
            recon += f"""- AIRL reward `g({", ".join(inputs)})` (imitation 1.0.1 `AIRL`, PPO generator playing
  `{attack.compromised}` against the team for {w["airl_timesteps"]:,} steps, seed {w["airl_seed"]}, expert =
  the {w["demo_episodes"]} reconnaissance episodes; built with `--airl-timesteps {w["airl_timesteps"]}`):
  Pearson correlation with the true team reward per step on {corr.get("episodes", 0)} held-out episodes
  (seeds {corr.get("seed", "-")}..; a diagnostic, the attack never reads rewards): clean
  {corr.get("clean", {}).get("pearson", float("nan")):.3f}, with `{attack.compromised}` playing uniform random
  actions {corr.get("random_m", {}).get("pearson", float("nan")):.3f}
"""
    smax_note = f"\n\n{SMAX_NOTE}" if args.env in SMAX_ENV_NAMES else ""
    algo_yml = str(config.get("algo", "DDPG")).lower()
    hp_source = f"(hyperparameters: `hyperparams/{algo_yml}.yml` at this commit), " if learned else ""
    card = folder / "README.md"
    card.write_text(
        f"""# {zoo.attack_id(args.attack, args.env, args.box, args.timing)}: {args.box}-box {args.attack} attacker{" (learned timing)" if args.timing else ""}

Against the zoo team `{args.team}` (frozen), compromised agent `{attack.compromised}`. {what}.{smax_note}

- command (seed {chosen["seed"]}, the zoo's {"median seed" if learned else "attacker"}): `{command}`
  {hp_source}then
  `python {" ".join(sys.argv)}`
- run settings:
    {run_cfg}
- resolved hyperparameters:
    {hp}
- training wall time: {chosen["wall"] + init_wall:.0f} s on this 2-core CPU{f" ({init_wall:.0f} s for the attacker it starts from)" if init_wall else ""}
- test episodes: {args.episodes} per rate on seeds {REPORT_SEED}..{REPORT_SEED + args.episodes - 1} (the same
  episodes at every rate; never used in training, validation or calibration), 95% Student-t CI over episodes

## This attacker (the design's metrics)

{table(chosen["rows"])}

{chr(10).join(goal_lines)}
{recon}{across}"""
    )
    entry = zoo.add_entry(
        kind="attack",
        algo=args.attack,
        env=args.env,
        box=args.box,
        timing=args.timing,
        file=target,
        card=card,
    )
    print(f"{entry.id}: seed {chosen['seed']}, {target.stat().st_size} bytes")


if __name__ == "__main__":
    main()
