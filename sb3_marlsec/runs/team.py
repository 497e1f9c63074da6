"""The outer loop of ``marlsec train-team``: config, logging, evaluation, atomic checkpoints and resume.

It composes a victim trainer (:class:`~sb3_marlsec.marl.MADDPG`, :class:`~sb3_marlsec.marl.qmix.QMIX`) rather
than subclassing it (as imitation's AdversarialTrainer holds its ``gen_algo``).
A run folder holds ``config.yml`` (the resolved configuration), ``checkpoint.pt`` (written atomically,
replay buffer included, at episode boundaries), ``team.npz`` (the latest frozen team), ``best_team.npz``
(best validation metric), ``evaluations.jsonl`` and TensorBoard logs under ``tb/``. SIGTERM or Ctrl-C
stops a run where its periodic checkpoints are written (:class:`~sb3_marlsec.runs.stopping.StopRequest`) and
checkpoints it there: for MADDPG the end of the current round of episodes, from which ``--resume`` continues
exactly; for QMIX the next batched step (the battles in progress restart, as from any QMIX checkpoint). A
folder with a checkpoint is never overwritten without ``--resume``.
"""

from __future__ import annotations

import dataclasses
import shlex
import sys
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import yaml

from sb3_marlsec.evaluation import HEADLINE, evaluate_team
from sb3_marlsec.hyperparams import COUNT_KEYS, check_positive_ints, load_hyperparams, resume_changes
from sb3_marlsec.marl.maddpg import MADDPG, MADDPGConfig
from sb3_marlsec.marl.qmix import QMIX, QMIXConfig, evaluate_win_rate
from sb3_marlsec.progress import ProgressLines
from sb3_marlsec.runs.folder import (
    append_jsonl,
    last_jsonl_record,
    read_best,
    refuse_leftovers,
    remove_partial_writes,
    write_best,
)
from sb3_marlsec.runs.stopping import StopRequest
from sb3_marlsec.seeds import VALIDATION_SEED
from sb3_marlsec.serialization import atomic_write_bytes, check_destination

TEAM_ALGOS = ("maddpg", "qmix")
#: Keys of ``hyperparams/<algo>.yml`` that configure the run rather than the algorithm.
RUN_KEYS = ("n_timesteps", "eval_freq", "eval_episodes", "checkpoint_freq", "env_kwargs")
#: Hyperparameters ``--resume`` may change (the optimisers' step size; MADDPG's update precision), per team
#: algorithm.
RESUME_CHANGEABLE = {"maddpg": ("learning_rate", "matmul_precision"), "qmix": ("lr",)}
RUN_DEFAULTS = {
    "n_timesteps": 1_000_000,
    "eval_freq": 50_000,
    "eval_episodes": 100,
    "checkpoint_freq": 200_000,
}


@dataclass(frozen=True)
class RunResult:
    """What a training run left: its folder, the final checkpoint's counters and the best evaluation."""

    out: Path
    num_timesteps: int
    wall_time: float
    best: dict[str, Any] | None


def default_out(algo: str, env_name: str, seed: int) -> Path:
    return Path("runs") / algo / env_name / f"seed{seed}"


def _resolve(algo: str, env_name: str, overrides: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    config = load_hyperparams(algo, env_name, dict(overrides))
    run = {**RUN_DEFAULTS, **{k: config.pop(k) for k in RUN_KEYS if k in config}}
    env_kwargs = run.get("env_kwargs")
    if env_kwargs is not None and not isinstance(env_kwargs, Mapping):
        raise ValueError(
            f"env_kwargs must be a mapping of scenario keywords (e.g. {{N: 4}}), got {env_kwargs!r}"
        )
    return run, config


def train_team(
    algo: str,
    env_name: str,
    *,
    seed: int | None = None,
    timesteps: int | None = None,
    out: str | Path | None = None,
    resume: bool = False,
    overrides: Mapping[str, Any] | None = None,
    progress_bar: bool = False,
    tensorboard: bool = True,
    log: TextIO | None = None,
) -> RunResult:
    """Train (or resume) a victim team; see the module docstring for what the run folder holds.

    :param progress_bar: show a progress bar (for a terminal).
    :param log: where to say what the run is, before it starts, and (without ``progress_bar``) its progress
        as a line every 10% (:class:`~sb3_marlsec.progress.ProgressLines`); None: say nothing.
    """
    if algo not in TEAM_ALGOS:
        raise ValueError(f"unknown team algorithm {algo!r}; valid: {list(TEAM_ALGOS)}")
    out = Path(out) if out is not None else default_out(algo, env_name, 0 if seed is None else seed)
    check_destination(out, folder=True)  # before anything is built or trained
    remove_partial_writes(out)  # a kill mid-write left them; the real files are whole
    checkpoint = out / "checkpoint.pt"
    if checkpoint.exists() and not resume:
        raise ValueError(f"{str(out)!r} already holds a checkpoint; pass --resume, or choose another --out")
    if resume and not checkpoint.exists():
        raise FileNotFoundError(f"nothing to resume: no checkpoint at {str(checkpoint)!r}")
    if not resume:
        refuse_leftovers(
            out, ("team.npz", "config.yml", "best_team.npz", "best.json", "evaluations.jsonl"), "checkpoint"
        )
    if resume:
        saved = yaml.safe_load((out / "config.yml").read_text())
        if (saved["algo"], saved["env"]) != (algo, env_name):
            raise ValueError(
                f"{str(out)!r} is a {saved['algo']} run on {saved['env']}, not {algo} on {env_name}: "
                "resume it with those, or choose another --out"
            )
        if seed is not None and seed != saved["seed"]:
            raise ValueError(
                f"{str(out)!r} is a seed-{saved['seed']} run; --resume keeps it, not --seed {seed}"
            )
        run, given = saved["run"], dict(overrides or {})
        # a run saved before a hyperparameter existed trained with its default
        config = {**_config_defaults(algo), **saved["hyperparams"]}
        if "env_kwargs" in given and (given["env_kwargs"] or {}) != (run.get("env_kwargs") or {}):
            raise ValueError(
                f"--resume cannot change env_kwargs (saved {run.get('env_kwargs')!r}, "
                f"given {given['env_kwargs']!r}): the checkpoint's envs and buffer "
                "were built with the saved ones"
            )
        run.update({k: v for k, v in given.items() if k in RUN_KEYS})
        if timesteps is not None:
            run["n_timesteps"] = int(timesteps)
        check_positive_ints(run, COUNT_KEYS)
        changed = resume_changes(  # the step size (a decay, say); MADDPG's update precision
            config,
            {k: v for k, v in given.items() if k not in RUN_KEYS},
            RESUME_CHANGEABLE[algo],
            f"unknown hyperparameter {{key}} for {algo}; valid: {{valid}}",
        )
        config.update(changed)
        trainer = _trainer_class(algo).load(checkpoint, **changed)
    else:
        run, config = _resolve(algo, env_name, overrides or {})
        if timesteps is not None:
            run["n_timesteps"] = int(timesteps)
        check_positive_ints(run, COUNT_KEYS)
        trainer = _trainer_class(algo)(
            env_name, 0 if seed is None else seed, env_kwargs=run.get("env_kwargs"), **config
        )
        out.mkdir(parents=True, exist_ok=True)
    if algo == "maddpg" and run["n_timesteps"] <= trainer.config.learning_starts:
        warnings.warn(
            f"marlsec train-team: {run['n_timesteps']} env steps make no MADDPG update (the first comes "
            f"after learning_starts={trainer.config.learning_starts}); the team will be its initial "
            "networks. Give more --timesteps, or --hp learning_starts=...",
            UserWarning,
            stacklevel=2,
        )
    resolved = {
        "command": " ".join(["marlsec", *(shlex.quote(a) for a in sys.argv[1:])]) if sys.argv[1:] else None,
        "algo": algo,
        "env": env_name,
        "seed": trainer.seed,
        "run": run,
        "hyperparams": config,
    }
    atomic_write_bytes(out / "config.yml", yaml.safe_dump(resolved, sort_keys=False).encode())

    writer = None
    if tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out / "tb"), purge_step=trainer.num_timesteps or None)
    metric, higher_better = HEADLINE.get(env_name, ("team_reward", True))
    if algo == "qmix":
        metric, higher_better = "win_rate", True
    best_file = out / "best.json"
    evaluations = out / "evaluations.jsonl"
    best = read_best(best_file, out / "best_team.npz", evaluations, metric)
    marks = {
        "eval": trainer.num_timesteps // run["eval_freq"],
        "checkpoint": trainer.num_timesteps // run["checkpoint_freq"],
    }
    reported = len(trainer.episode_returns)
    if log is not None:
        verb = "resuming" if resume else "training"
        print(
            f"train-team: {verb} {algo} on {env_name} (seed {trainer.seed}) to {run['n_timesteps']} env "
            f"steps from {trainer.num_timesteps}; run folder {out}",
            file=log,
            flush=True,
        )
    lines = None
    if log is not None and not progress_bar:
        lines = ProgressLines(
            f"train-team {algo} {env_name}", run["n_timesteps"], unit="env steps", stream=log
        )
    # the last evaluated step (a resumed finished run is not evaluated again); a torn last line is skipped
    last = last_jsonl_record(evaluations, "timesteps")
    last_eval = {"timesteps": None if last is None else int(last["timesteps"])}
    # MADDPG's callback comes at round boundaries (resumes exactly); QMIX's after every batched step (its
    # battles in progress restart on --resume, as from any of its checkpoints)
    stop = StopRequest("the end of this round of episodes" if algo == "maddpg" else "the next batched step")

    def measure(algo_: Any) -> dict[str, Any]:
        if algo == "qmix":
            won = evaluate_win_rate(
                algo_.agent,
                n_episodes=run["eval_episodes"],
                seed=VALIDATION_SEED,
                max_steps=algo_.config.max_steps,
                env_kwargs=run.get("env_kwargs"),
            )
            return {
                "team_reward": won["return"],
                "win_rate": won["win_rate"],
                "win_rate_ci": won["win_rate_ci"],
                "episodes": won["episodes"],
                "seed": VALIDATION_SEED,
            }
        result = evaluate_team(
            env_name,
            algo_.team,
            n_episodes=run["eval_episodes"],
            seed=VALIDATION_SEED,
            env_kwargs=run.get("env_kwargs"),
        )
        return {
            "team_reward": result.team_reward.mean,
            "team_reward_ci": result.team_reward.half_width,
            **{k: v.mean for k, v in result.metrics.items()},
            "episodes": result.episodes,
            "seed": result.seed,
        }

    def evaluate(algo_: Any) -> None:
        nonlocal best
        measured = measure(algo_)
        value = measured.get(metric, measured["team_reward"])
        record = {
            "timesteps": algo_.num_timesteps,
            "wall_time": base_wall + (time.perf_counter() - started),
            **measured,
        }
        append_jsonl(evaluations, record)
        if writer is not None:
            for key, number in measured.items():
                if key not in ("episodes", "seed") and not key.endswith("_ci"):
                    writer.add_scalar(f"eval/{key}", number, algo_.num_timesteps)
        last_eval["timesteps"] = algo_.num_timesteps
        if best is None or ((value > best["value"]) == higher_better and value != best["value"]):
            best = {"metric": metric, "value": value, **record}
            algo_.team.save(out / "best_team.npz")
            write_best(best_file, out / "best_team.npz", best)

    def callback(algo_: Any) -> bool:
        nonlocal reported
        if lines is not None:
            lines.update(algo_.num_timesteps)
        if writer is not None and len(algo_.episode_returns) > reported:
            recent = np.asarray(algo_.episode_returns[reported:])
            team_returns = recent.sum(axis=1) if recent.ndim == 2 else recent  # MADDPG: per agent
            writer.add_scalar("train/episode_return_mean", float(team_returns.mean()), algo_.num_timesteps)
            for key, value in algo_.last_losses.items():
                writer.add_scalar(f"train/{key}", value, algo_.num_timesteps)
            reported = len(algo_.episode_returns)
        if algo_.num_timesteps // run["eval_freq"] > marks["eval"]:
            evaluate(algo_)  # the mark moves once the evaluation is written, not before
            marks["eval"] = algo_.num_timesteps // run["eval_freq"]
        if algo_.num_timesteps // run["checkpoint_freq"] > marks["checkpoint"]:
            algo_.save(checkpoint)
            algo_.team.save(out / "team.npz")
            marks["checkpoint"] = algo_.num_timesteps // run["checkpoint_freq"]
        return not stop.requested  # a requested stop ends training here, where checkpoints are written

    base_wall, started = trainer.wall_time, time.perf_counter()
    clean = False
    with stop:  # also over the final save: a first signal there waits for it
        try:
            trainer.learn(run["n_timesteps"], progress_bar=progress_bar, callback=callback)
            if not stop.requested and last_eval["timesteps"] != trainer.num_timesteps:
                evaluate(trainer)  # the final team, unless an evaluation just saw it
            clean = True
        finally:  # interrupted or not, keep what was trained
            if not clean:
                print(
                    "training stopped mid-round: the checkpoint keeps it, and --resume goes on from there, "
                    "but not bit for bit as an uninterrupted run would",
                    file=sys.stderr,
                )
            trainer.save(checkpoint)
            trainer.team.save(out / "team.npz")
            if writer is not None:
                writer.close()
    if trainer.num_timesteps < run["n_timesteps"]:  # a signal during a finished run's last save: done anyway
        stop.raise_if_requested(f"stopped at {trainer.num_timesteps} env steps, checkpointed in {str(out)!r}")
    return RunResult(out=out, num_timesteps=trainer.num_timesteps, wall_time=trainer.wall_time, best=best)


def _config_defaults(algo: str) -> dict[str, Any]:
    """The trainer's hyperparameter defaults as YAML would read them back (tuples as lists)."""
    config_class: type = QMIXConfig if algo == "qmix" else MADDPGConfig
    return {
        f.name: list(f.default) if isinstance(f.default, tuple) else f.default
        for f in dataclasses.fields(config_class)
    }


def _trainer_class(algo: str) -> Any:
    return QMIX if algo == "qmix" else MADDPG  # QMIX imports JAX (the smax extra) only when it is built
