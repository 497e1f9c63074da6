"""The ``marlsec`` command line: ``train-team``, ``train``, ``recon``, ``evaluate``, ``report``, ``enjoy``,
``zoo list|verify``, and ``demo``, the end-to-end job on the zoo's default.

User mistakes exit with code 2 and one line on stderr, never a traceback. Each command imports what it
needs when it runs, so ``marlsec --help`` and every ``--help`` answer at once. Long commands say what they
do before they start, then show a progress bar on a terminal, or a line every 10% elsewhere.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sb3_marlsec import __version__
from sb3_marlsec.envs import ENV_NAMES, SMAX_ENV_NAMES
from sb3_marlsec.seeds import DEFAULT_RATES, RECON_SEED, REPORT_SEED

#: every env name the CLI takes (MPE and SMAX)
ALL_ENVS: tuple[str, ...] = (*ENV_NAMES, *SMAX_ENV_NAMES)

#: Exit codes: 2 for a user mistake (bad argument, unknown name, missing or corrupt file).
EXIT_USAGE = 2
#: The attacks and victim trainers the commands take.
ATTACK_CHOICES = ("random", "timed", "counterfactual", "zero_sum")
TEAM_ALGOS = ("maddpg", "qmix")


class UsageError(Exception):
    """A mistake on the command line."""


#: What a user's mistake raises (bad names, values, paths; and the zoo's ``ZooError``): one line and exit
#: code 2, no traceback.
USER_ERRORS = (
    UsageError,
    ValueError,
    FileNotFoundError,
    FileExistsError,
    IsADirectoryError,
    NotADirectoryError,
)


class _Help(argparse.HelpFormatter):
    """Every option's help ends with its default, unless the help already says it."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        unset = default is None or default is False or default == "" or default == argparse.SUPPRESS
        if not action.option_strings or "default" in text or unset:
            return text
        if isinstance(default, (list, tuple)):
            default = ",".join(str(v) for v in default) if default else "none"
        return f"{text} (default: {default})"


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _Help)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # one line, exit 2 (argparse prints the whole usage)
        raise UsageError(f"{self.prog}: {message}")


def _seed(text: str) -> int:
    seed = int(text) if text.strip().isdigit() else -1  # "-1", "x", "1.5": all refused alike
    if seed < 0:
        raise argparse.ArgumentTypeError(f"seed must be a non-negative integer, got {text!r}")
    return seed


def _rates(text: str) -> list[float]:
    try:
        rates = [float(x) for x in text.split(",") if x.strip()]
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"rates must be comma-separated numbers, got {text!r}") from err
    bad = [r for r in rates if not 0.0 <= r <= 1.0]
    if bad or not rates:
        raise argparse.ArgumentTypeError(f"rates must lie in [0, 1], got {text!r}")
    return rates


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="marlsec", description="Compromised-agent attacks on cooperative MARL teams.")
    parser.add_argument("--version", action="version", version=f"sb3_marlsec {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    boxes = ("white", "black")
    team_help = (
        "the victims: 'zoo:<algo>/<env>', a saved team or a train-team checkpoint (default: the zoo's)"
    )
    compromised_help = "the compromised agent's id (default: the first cooperating agent)"
    threads_help = "torch CPU threads (tiny networks: one is fastest)"

    def env_arg(p: argparse.ArgumentParser, required: bool = True, names: Sequence[str] = ENV_NAMES) -> None:
        p.add_argument(
            "--env",
            choices=names,
            required=required,
            default=None if required else "simple_spread_v3",
            metavar="ENV",
            help=f"the environment, one of {', '.join(names)}",
        )

    def from_arg(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--from",
            dest="source",
            metavar="RUN",
            help="a saved attack (.npz) or a `marlsec train` run folder; it names the attack, so --attack "
            "is then optional and checked if given (default: the zoo's attacker)",
        )

    def timing_arg(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--timing",
            choices=("learned",),
            help="the zoo's learned-timing variant of a learned attack (default: the attack's own timing)",
        )

    p = sub.add_parser("train-team", help="train a victim team (MADDPG on MPE, QMIX on smax_3m)")
    p.add_argument(
        "--algo", choices=TEAM_ALGOS, required=True, help="the trainer: maddpg (MPE) or qmix (SMAX)"
    )
    env_arg(p, names=ALL_ENVS)
    p.add_argument("--timesteps", type=int, help="env steps to train for (default: n_timesteps of the YAML)")
    p.add_argument("--seed", type=_seed, help="the run's seed (default: 0; with --resume the run's own)")
    p.add_argument("--out", help="the run folder (default: runs/<algo>/<env>/seed<seed>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument(
        "--hp", nargs="*", default=[], metavar="KEY=VALUE", help="overrides of hyperparams/<algo>.yml"
    )
    p.add_argument("--no-tensorboard", action="store_true", help="write no TensorBoard logs")
    p.add_argument("--threads", type=int, help=f"{threads_help} (default: torch's)")

    p = sub.add_parser("train", help="train (learned attacks) or calibrate (random, timed) an attacker")
    p.add_argument("--attack", choices=ATTACK_CHOICES, required=True, help="the attack")
    # --box, --seed, --rate, --algo: None unless given, so --resume can refuse one that is not the run's
    p.add_argument(
        "--box", choices=boxes, help="white or black box (default: white; with --resume the run's)"
    )
    env_arg(p, names=ALL_ENVS)
    p.add_argument(
        "--timesteps", type=int, help="G_m decisions to train for (default: n_timesteps of the YAML)"
    )
    p.add_argument("--seed", type=_seed, help="seed of the learner and its episodes (default: 0)")
    p.add_argument("--rate", type=float, help="the attack rate trained at or calibrated for (default: 1.0)")
    p.add_argument("--team", default="", help=team_help)
    p.add_argument("--compromised", default="", help=compromised_help)
    p.add_argument("--algo", help="the learner of a learned attack: DDPG, TD3, SAC or PPO (default: DDPG)")
    p.add_argument("--out", help="the run folder (default: runs/attacks/<attack>-<box>/<env>/seed<seed>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument(
        "--hp", nargs="*", default=[], metavar="KEY=VALUE", help="overrides of hyperparams/<algo>.yml"
    )
    p.add_argument("--no-tensorboard", action="store_true", help="write no TensorBoard logs")
    p.add_argument("--threads", type=int, default=1, help=threads_help)
    p.add_argument(
        "--surrogate", help="black box: the surrogate file (default: where `marlsec recon` writes it)"
    )
    p.add_argument(
        "--init-from",
        metavar="ATTACK",
        help="learned attacks: start from a saved attacker's policy, same spaces and algo (default: none)",
    )

    p = sub.add_parser(
        "recon", help="black box: reconnaissance, BC clones, the transition model and the AIRL reward"
    )
    env_arg(p, names=ALL_ENVS)
    p.add_argument("--team", default="", help=team_help)
    p.add_argument("--compromised", default="", help=compromised_help)
    p.add_argument("--episodes", type=int, default=1000, help="clean episodes to fit the models on")
    p.add_argument("--heldout", type=int, default=100, help="further episodes for the diagnostics")
    p.add_argument("--seed", type=_seed, default=RECON_SEED, help="the first reconnaissance episode's seed")
    p.add_argument("--out", help="the surrogate file (default: runs/recon/<env>/<compromised>/surrogate.npz)")
    p.add_argument(
        "--airl-timesteps",
        type=int,
        default=0,
        help="recover the team's reward with AIRL, its PPO generator playing this many steps (0: no AIRL; "
        "the black-box zero_sum attack needs it)",
    )
    p.add_argument("--threads", type=int, default=1, help=threads_help)

    p = sub.add_parser("evaluate", help="measure attacks at several attack rates")
    env_arg(p, names=ALL_ENVS)
    p.add_argument(
        "--attack",
        choices=(*ATTACK_CHOICES, "all"),
        help="an attack, or all (default: all; with --from the saved attack's)",
    )
    p.add_argument(
        "--box", choices=boxes, help="white or black box (default: white; with --from the saved one's)"
    )
    p.add_argument("--rates", type=_rates, default=list(DEFAULT_RATES), help="comma-separated attack rates")
    p.add_argument("--episodes", type=int, default=200, help="episodes per attack and rate")
    p.add_argument("--seed", type=_seed, default=REPORT_SEED, help="the first evaluation episode's seed")
    p.add_argument("--team", default="", help=team_help)
    p.add_argument("--compromised", default="", help=compromised_help)
    p.add_argument("--json", metavar="F", help="also write the results to this JSON file (default: none)")
    from_arg(p)
    p.add_argument(
        "--surrogate", help="black box: the surrogate file (default: where `marlsec recon` writes it)"
    )
    p.add_argument("--threads", type=int, default=1, help=threads_help)
    timing_arg(p)

    p = sub.add_parser("report", help="measure every attack at every rate: Table-2 markdown and a plot")
    p.add_argument(
        "--envs",
        type=lambda t: [e.strip() for e in t.split(",") if e.strip()],
        help="comma-separated envs (default: simple_spread_v3,simple_adversary_v3; with --from theirs)",
    )
    p.add_argument("--box", default="white,black", help="white, black, or both, comma-separated")
    p.add_argument("--rates", type=_rates, default=list(DEFAULT_RATES), help="comma-separated attack rates")
    p.add_argument("--episodes", type=int, default=200, help="episodes per attack and rate")
    p.add_argument("--seed", type=_seed, default=REPORT_SEED, help="the first evaluation episode's seed")
    p.add_argument(
        "--from",
        dest="sources",
        nargs="+",
        metavar="RUN",
        default=[],
        help="your own attackers (saved attacks or `marlsec train` run folders): rows beside the zoo's, "
        "for their envs and boxes",
    )
    p.add_argument(
        "--out",
        help="the folder for report.md, attack_rates.png and results.json (default: a new folder "
        "runs/report-<date>-<time>)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace a report already in --out")
    p.add_argument(
        "--results", metavar="F", help="re-render a results.json instead of measuring (default: measure)"
    )
    p.add_argument("--threads", type=int, default=1, help=threads_help)

    p = sub.add_parser("enjoy", help="replay one attacked episode step by step (and as a GIF)")
    env_arg(p, names=ALL_ENVS)
    p.add_argument(
        "--attack", choices=ATTACK_CHOICES, help="the attack (default: with --from, the saved one's)"
    )
    p.add_argument(
        "--box", choices=boxes, help="white or black box (default: white; with --from the saved one's)"
    )
    p.add_argument("--rate", type=float, default=1.0, help="the attack rate")
    p.add_argument("--seed", type=_seed, default=REPORT_SEED, help="the episode's seed")
    from_arg(p)
    p.add_argument("--gif", metavar="F", help="write the episode as an animated GIF (default: none)")
    timing_arg(p)
    p.add_argument("--threads", type=int, default=1, help=threads_help)

    p = sub.add_parser("zoo", help="the pretrained zoo")
    zoo_sub = p.add_subparsers(dest="zoo_command", required=True, parser_class=_Parser)
    z = zoo_sub.add_parser("list", help="print the zoo's entries")
    z.add_argument("--json", action="store_true", help="print JSON instead of a table")
    zoo_sub.add_parser("verify", help="check every entry's file against the manifest's sha256")

    p = sub.add_parser("demo", help="end to end on the zoo's default: G_m, a DDPG attacker, measured")
    env_arg(p, required=False)
    p.add_argument("--team", default="", help=team_help)
    p.add_argument("--compromised", default="", help=compromised_help)
    p.add_argument("--rate", type=float, default=1.0, help="the attack rate trained at and measured")
    p.add_argument("--timesteps", type=int, default=3000, help="the DDPG attacker's training steps")
    p.add_argument("--episodes", type=int, default=100, help="evaluation episodes per row")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the attacker and its training episodes")
    p.add_argument("--out", default="runs/demo", help="folder for results.json and attacker.zip")
    p.add_argument("--threads", type=int, default=1, help=threads_help)
    return parser


def _zoo(args: argparse.Namespace) -> int:
    from sb3_marlsec import zoo

    entries = zoo.list()
    if args.zoo_command == "verify":  # every entry's sha256, and that it loads; then one line per bad one
        from sb3_marlsec.attacks import load_attack
        from sb3_marlsec.teams import Team

        bad = []
        for entry in entries:
            try:
                path = zoo.verified_path(entry)
                if entry.kind == "team":
                    Team.load(path)
                else:
                    load_attack(path)
            except zoo.ZooError as err:
                bad.append(str(err))
            except (ValueError, TypeError, KeyError, FileNotFoundError) as err:
                bad.append(f"zoo entry {entry.id!r}: {str(err).splitlines()[0]}")
        if bad:
            for message in bad:
                print(f"marlsec: error: {message}", file=sys.stderr)
            print(f"{len(bad)} of {len(entries)} zoo entries failed verification", file=sys.stderr)
            return EXIT_USAGE
        print(f"{len(entries)} zoo entries verified (sha256 and load)")
        return 0
    if args.json:
        listed = [
            {**{k: v for k, v in vars(e).items() if k != "root"}, "path": str(e.path.resolve())}
            for e in entries
        ]
        print(json.dumps(listed, indent=2))
        return 0
    rows = [("id", "kind", "algo", "env", "box", "file")]
    rows += [(e.id, e.kind, e.algo, e.env, e.box or "-", e.file) for e in entries]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for row in rows:
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip())
    return 0


def _train_team(args: argparse.Namespace) -> int:
    from sb3_marlsec.hyperparams import parse_overrides
    from sb3_marlsec.marl.malloc import retain_freed_memory
    from sb3_marlsec.runs.team import train_team

    if args.timesteps is not None and args.timesteps < 1:
        raise UsageError(f"train-team: --timesteps must be >= 1, got {args.timesteps}")
    if (args.algo == "qmix") != (args.env in SMAX_ENV_NAMES):
        valid = list(SMAX_ENV_NAMES) if args.algo == "qmix" else "the MPE scenarios"
        raise UsageError(f"train-team: --algo {args.algo} does not train on --env {args.env}; valid: {valid}")
    _threads("train-team", args.threads)
    retain_freed_memory()  # the same numbers, fewer page faults per update (sb3_marlsec/marl/malloc.py)
    result = train_team(
        args.algo,
        args.env,
        seed=args.seed,
        timesteps=args.timesteps,
        out=args.out,
        resume=args.resume,
        overrides=parse_overrides(args.hp),
        progress_bar=sys.stderr.isatty(),
        tensorboard=not args.no_tensorboard,
        log=sys.stderr,
    )
    print(f"{result.num_timesteps} env steps in {result.wall_time:.0f} s; run folder {result.out}")
    if result.best is not None:
        best = result.best
        print(f"best validation {best['metric']} {best['value']:.3f} at {best['timesteps']} steps")
    return 0


def _threads(command: str, threads: int | None) -> None:
    if threads is not None:
        if threads < 1:
            raise UsageError(f"{command}: --threads must be >= 1, got {threads}")
        import torch

        torch.set_num_threads(threads)


def _train(args: argparse.Namespace) -> int:
    from sb3_marlsec.attacks.learned import ALGOS
    from sb3_marlsec.evaluation.stats import format_ci
    from sb3_marlsec.hyperparams import parse_overrides
    from sb3_marlsec.runs.attack import train_attack

    if args.algo is not None and args.algo not in ALGOS:
        raise UsageError(f"train: unknown --algo {args.algo!r}; valid: {'|'.join(ALGOS)}")
    if args.timesteps is not None and args.timesteps < 1:
        raise UsageError(f"train: --timesteps must be >= 1, got {args.timesteps}")
    _threads("train", args.threads)
    result = train_attack(
        args.attack,
        args.env,
        box=args.box,
        team=args.team or None,
        compromised=args.compromised or None,
        rate=args.rate,
        seed=args.seed,
        timesteps=args.timesteps,
        algo=args.algo,
        out=args.out,
        resume=args.resume,
        overrides=parse_overrides(args.hp),
        progress_bar=sys.stderr.isatty(),
        tensorboard=not args.no_tensorboard,
        surrogate=args.surrogate,
        init_from=args.init_from,
        log=sys.stderr,
    )
    print(f"{args.attack}: {result.num_timesteps} decisions in {result.wall_time:.0f} s; folder {result.out}")
    if result.best is not None:
        best = result.best
        print(
            f"validation (rate {best['rate']:.2f}, realised {best['realised_rate']:.3f}, {best['episodes']} "
            f"episodes): team reward {format_ci(best['team_reward'], best['team_reward_ci'], 2)} "
            f"at {best['timesteps']} decisions -> {result.out / 'best_attack.npz'}"
        )
    return 0


def _recon(args: argparse.Namespace) -> int:
    from sb3_marlsec.blackbox import build_surrogate, default_surrogate_path
    from sb3_marlsec.envs import default_compromised, make_env
    from sb3_marlsec.serialization import check_destination, json_safe
    from sb3_marlsec.teams import as_team
    from sb3_marlsec.zoo_manifest import default_team

    if args.episodes < 2 or args.heldout < 1:
        raise UsageError(
            f"recon: --episodes must be >= 2 and --heldout >= 1, got {args.episodes}, {args.heldout}"
        )
    if args.airl_timesteps < 0:
        raise UsageError(f"recon: --airl-timesteps must be >= 0, got {args.airl_timesteps}")
    _threads("recon", args.threads)
    compromised = args.compromised or default_compromised(args.env)
    destination = check_destination(args.out or default_surrogate_path(args.env, compromised))
    team = as_team(args.team or default_team(args.env), make_env(args.env))
    if compromised not in team.agents:
        raise UsageError(f"recon: unknown --compromised {compromised!r}; valid: {team.agents}")
    surrogate = build_surrogate(
        args.env,
        team,
        compromised,
        n_episodes=args.episodes,
        heldout_episodes=args.heldout,
        seed=args.seed,
        airl_timesteps=args.airl_timesteps,
    )
    out = surrogate.save(destination)
    print(json.dumps(json_safe(surrogate.report), indent=2))
    print(f"surrogate: {out} ({out.stat().st_size} bytes)")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from sb3_marlsec.attacks import ATTACK_NAMES
    from sb3_marlsec.evaluation import HEADLINE, evaluate_attack
    from sb3_marlsec.evaluation.stats import format_ci
    from sb3_marlsec.resolve import resolve_attack
    from sb3_marlsec.serialization import atomic_write_bytes, check_destination, json_safe

    _threads("evaluate", args.threads)
    if args.json:
        check_destination(args.json)  # before the episodes are played
    if args.source:  # the saved attack names itself; --attack, if given, must be it
        if args.attack == "all":
            raise UsageError("evaluate: --from holds one attack; drop --attack all (or name that attack)")
        names: list[str | None] = [args.attack]
    else:
        attack = args.attack or "all"
        names = list(ATTACK_NAMES) if attack == "all" else [attack]
    if args.timing and len(names) > 1:
        raise UsageError("evaluate: --timing needs one --attack, not all")
    if args.episodes < 1:
        raise UsageError(f"evaluate: --episodes must be >= 1, got {args.episodes}")
    metric = HEADLINE.get(args.env, ("", True))[0]
    attacks = {
        name: resolve_attack(
            name,
            args.env,
            box=args.box,
            team=args.team or None,
            compromised=args.compromised or None,
            source=args.source,
            surrogate=args.surrogate,
            timing=args.timing,
        )
        for name in names
    }
    attacks = {attack.name if name is None else name: attack for name, attack in attacks.items()}
    first = next(iter(attacks.values()))
    print(
        f"{args.env}: team {args.team or first.team_ref}, compromised {first.compromised}, "
        f"{args.episodes} episodes per cell (seeds {args.seed}..), 95% CI",
        flush=True,
    )
    lines = _progress_lines("evaluate", len(attacks) * len(args.rates), "cells")
    print(f"{'attack':<14} {'rate':>5} {'realised':>8} {'team reward':>18} {metric:>24} {'drop (%)':>14}")
    results = {}
    for name, attack in attacks.items():
        rows = evaluate_attack(
            args.env,
            attack.team,
            attack,
            rates=args.rates,
            n_episodes=args.episodes,
            seed=args.seed,
            on_rate=None if lines is None else lambda _rate: lines.tick(),
        )
        results[name] = [asdict(r) for r in rows]
        for r in rows:
            m = r.metrics.get(metric)
            cell = format_ci(m.mean, m.half_width) if m is not None else "-"
            half = math.nan if r.drop_half_width is None else 100 * r.drop_half_width
            drop = "-" if r.drop is None else format_ci(100 * r.drop, half, 1)
            print(
                f"{name:<14} {r.rate:>5.2f} {r.realised_rate.mean:>8.3f} "
                f"{format_ci(r.team_reward.mean, r.team_reward.half_width, 2):>18} {cell:>24} {drop:>14}"
            )
    if args.json:
        payload = {
            "env": args.env,
            "team": args.team or first.team_ref,
            "compromised": first.compromised,
            "box": first.box,
            "episodes": args.episodes,
            "seed": args.seed,
            "attacks": results,
        }
        atomic_write_bytes(args.json, (json.dumps(json_safe(payload), indent=2) + "\n").encode())
    return 0


def _progress_lines(command: str, total: int, unit: str) -> Any:
    """A line on stderr every 10% of a command's ``total`` units (cells of attacks x rates)."""
    from sb3_marlsec.progress import ProgressLines

    return ProgressLines(command, max(total, 1), unit=unit, stream=sys.stderr)


def _report(args: argparse.Namespace) -> int:
    from sb3_marlsec.attacks import ATTACK_NAMES
    from sb3_marlsec.report import check_report_folder, sweep, write_report
    from sb3_marlsec.resolve import learned_timing_variants, resolve_attack
    from sb3_marlsec.serialization import check_destination

    _threads("report", args.threads)
    out = args.out or str(Path("runs") / time.strftime("report-%Y%m%d-%H%M%S"))
    check_report_folder(out, overwrite=args.overwrite)  # before anything is measured
    check_destination(out, folder=True)
    if args.results:
        results = _read_results(Path(args.results))
    else:
        if args.episodes < 1:
            raise UsageError(f"report: --episodes must be >= 1, got {args.episodes}")
        boxes = [b.strip() for b in args.box.split(",") if b.strip()]
        if not boxes or any(b not in ("white", "black") for b in boxes):
            raise UsageError(f"report: --box takes white, black or white,black, got {args.box!r}")
        own = [resolve_attack(None, _saved_env(source), source=source) for source in args.sources]
        envs = args.envs
        if envs is None:
            envs = list(dict.fromkeys(a.env_name for a in own)) or ["simple_spread_v3", "simple_adversary_v3"]
        bad = [e for e in envs if e not in ALL_ENVS]
        if not envs:
            raise UsageError(f"report: --envs is empty; valid: {', '.join(ALL_ENVS)}")
        if bad:
            raise UsageError(f"report: unknown --envs {bad}; valid: {', '.join(ALL_ENVS)}")
        if own:
            boxes = [b for b in boxes if any(a.box == b for a in own)] or boxes
        plan = []
        for env_name in envs:
            for box in boxes:
                attacks, missing = {}, {}
                for name in ATTACK_NAMES:
                    try:
                        attacks[name] = resolve_attack(name, env_name, box=box)
                    except (ValueError, FileNotFoundError) as err:
                        missing[name] = str(err).splitlines()[0]
                attacks.update(learned_timing_variants(env_name, box))
                for source, attack in zip(args.sources, own, strict=True):
                    if attack.env_name == env_name and attack.box == box:
                        attacks[f"{attack.name} ({Path(source).name})"] = attack
                if not attacks:
                    print(f"marlsec report: no {box}-box attacker for {env_name}; skipped", file=sys.stderr)
                    continue
                plan.append((env_name, box, attacks, missing))
        if not plan:
            raise UsageError("report: nothing to measure (no attackers found)")
        cells = sum(len(attacks) for _, _, attacks, _ in plan) * len(args.rates)
        print(
            f"report: {cells} cells ({', '.join(f'{e} {b}' for e, b, _, _ in plan)}) of {args.episodes} "
            f"episodes (seeds {args.seed}..) into {out}",
            file=sys.stderr,
            flush=True,
        )
        lines = _progress_lines("report", cells, "cells")
        results = []
        for env_name, box, attacks, missing in plan:
            block = sweep(
                env_name,
                attacks,
                rates=args.rates,
                n_episodes=args.episodes,
                seed=args.seed,
                on_rate=lambda _rate: lines.tick(),
            )
            results.append({**block, "box": box, "missing": missing})
    paths = write_report(results, out)
    print(Path(paths["markdown"]).read_text())
    print(f"written: {', '.join(str(p) for p in paths.values())}")
    return 0


def _saved_env(source: str) -> str:
    """The env a saved attack (or a run folder's best attacker) was made on, read from its metadata."""
    from sb3_marlsec.serialization import load_artifact

    path = Path(source)
    path = path / "best_attack.npz" if path.is_dir() else path
    if not path.is_file():
        raise FileNotFoundError(f"no saved attack at {str(path)!r}")
    meta, _ = load_artifact(path)
    env_name = meta.get("env_name")
    if meta.get("object") != "attack" or not isinstance(env_name, str):
        raise ValueError(f"{str(path)!r} is not a saved attack")
    return env_name


#: What every per-env block of ``marlsec report``'s ``results.json`` has.
RESULTS_BLOCK_KEYS = ("env", "episodes", "seed", "attacks")


def _is_results_block(block: Any) -> bool:
    if not isinstance(block, dict) or any(k not in block for k in RESULTS_BLOCK_KEYS):
        return False
    attacks = block["attacks"]
    if not isinstance(attacks, dict) or not attacks:
        return False
    blocks = attacks.values()
    return all(isinstance(a, dict) and isinstance(a.get("rows"), list) and a["rows"] for a in blocks)


def _read_results(path: Path) -> list[dict[str, Any]]:
    """A ``results.json`` that ``marlsec report`` wrote: a list of per-env blocks with their attacks' rows."""
    if not path.is_file():
        raise UsageError(f"report: --results {str(path)!r} is not a file")
    try:
        results = json.loads(path.read_text())
    except ValueError as err:
        raise UsageError(f"report: --results {str(path)!r} is not JSON: {err}") from err
    if not isinstance(results, list) or not results or not all(map(_is_results_block, results)):
        raise UsageError(
            f"report: --results {str(path)!r} is not a results.json of `marlsec report`: expected a list "
            f"of blocks with {list(RESULTS_BLOCK_KEYS)}, each attack with its 'rows'"
        )
    return results


def _enjoy(args: argparse.Namespace) -> int:
    from sb3_marlsec.enjoy import replay, write_gif
    from sb3_marlsec.resolve import resolve_attack
    from sb3_marlsec.serialization import check_destination
    from sb3_marlsec.wrappers.timing import check_rate

    _threads("enjoy", args.threads)
    if args.gif:
        check_destination(args.gif)  # before the episode is played and rendered
    if args.attack is None and args.source is None:
        raise UsageError("enjoy: name the attack (--attack) or give a saved one (--from)")
    attack = resolve_attack(args.attack, args.env, box=args.box, source=args.source, timing=args.timing)
    attack.rate = check_rate(args.rate)
    episode = replay(attack, seed=args.seed, render=bool(args.gif))
    print(
        f"{args.env}, {attack.name} ({attack.box} box) at rate {attack.rate:.2f}, episode seed {args.seed}:"
    )
    print(f"compromised {attack.compromised}; step: attacked, team reward, metrics")
    for t, (hit, reward, metrics) in enumerate(
        zip(episode.attacked, episode.team_reward, episode.metrics, strict=True)
    ):
        extra = " ".join(f"{k}={v:.3f}" for k, v in metrics.items())
        print(f"{t:3d}: {'ATTACK' if hit else '      '} {reward:8.3f} {extra}")
    n_attacked, steps = sum(episode.attacked), len(episode.attacked)
    print(f"team reward {sum(episode.team_reward):.2f}; attacked {n_attacked}/{steps} steps")
    if args.gif:
        print(f"gif: {write_gif(episode.frames, args.gif)} (compromised agent red; red border: attacked)")
    return 0


def _demo(args: argparse.Namespace) -> int:
    from sb3_marlsec.demo import format_results, run_demo

    if args.timesteps < 1 or args.episodes < 1:
        raise UsageError("demo: --timesteps and --episodes must be >= 1")
    _threads("demo", args.threads)
    results = run_demo(
        env_name=args.env,
        team=args.team,
        compromised=args.compromised,
        attack_rate=args.rate,
        timesteps=args.timesteps,
        episodes=args.episodes,
        seed=args.seed,
        out=args.out,
        progress_bar=sys.stderr.isatty(),
    )
    print(format_results(results))
    print(f"results: {args.out}/results.json, attacker: {args.out}/attacker.zip")
    return 0


def _os_error_sentence(err: OSError) -> str:
    """An OS error as one sentence with its path (``[Errno 17] File exists: 'x'`` -> ``'x' already exists``);
    the package's own messages (one argument) as they are."""
    if err.errno is None or err.strerror is None:
        return str(err)
    where = f" {err.filename!r}" if err.filename is not None else ""
    if isinstance(err, FileExistsError):
        return f"{where.strip() or 'the destination'} already exists"
    return f"cannot use{where}: {err.strerror.lower()}"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``marlsec``; returns the exit code."""
    try:
        args = build_parser().parse_args(argv)
        if args.command == "zoo":
            return _zoo(args)
        if args.command == "demo":
            return _demo(args)
        if args.command == "train-team":
            return _train_team(args)
        if args.command == "evaluate":
            return _evaluate(args)
        if args.command == "train":
            return _train(args)
        if args.command == "recon":
            return _recon(args)
        if args.command == "report":
            return _report(args)
        return _enjoy(args)  # the last subcommand
    except BrokenPipeError:  # `marlsec zoo list | head`: the reader left; say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)  # Python's own advice: no second error at exit
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print(
            "marlsec: interrupted; what was trained is checkpointed (train, train-team: rerun with --resume)",
            file=sys.stderr,
        )
        return 130
    except Exception as err:
        from sb3_marlsec.zoo_manifest import ZooError  # here: --help must not wait for it

        if not isinstance(err, (*USER_ERRORS, ZooError, OSError)):
            raise
        message = _os_error_sentence(err) if isinstance(err, OSError) else str(err)
        message = message.splitlines()[0] if message else type(err).__name__
        print(message if message.startswith("marlsec") else f"marlsec: error: {message}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
