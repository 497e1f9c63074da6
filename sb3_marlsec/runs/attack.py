"""The outer loop of ``marlsec train``: an attacker trained (or calibrated) against a frozen team.

It composes an :class:`~sb3_marlsec.attacks.Attack` (and, for the learned ones, its SB3 learner) rather
than subclassing anything, as imitation's AdversarialTrainer holds its ``gen_algo``, and mirrors
:mod:`sb3_marlsec.runs.team`. A run folder holds

- ``config.yml``: the resolved configuration (attack, env, team, compromised agent, rate, seed,
  hyperparameters of ``hyperparams/<algo>.yml`` with the command-line overrides, and the command);
- ``attack.npz``: the latest attacker (pickle-free, :func:`~sb3_marlsec.attacks.load_attack` reads it);
- ``best_attack.npz`` and ``best.json``: the attacker with the lowest validation team reward so far
  (white box: the team reward is known to the attacker there; validation seeds are never test seeds). A
  black-box run never selects by the team reward: it keeps its latest attacker, or with the run key
  ``black_selection: recovered_reward`` the one with the lowest validation return of its surrogate's AIRL
  reward ``g`` (what it knows of the team reward);
- ``evaluations.jsonl``: one line per periodic evaluation; ``tb/``: TensorBoard logs (SB3's and ours);
- learned attacks only: ``learner.pt`` (the SB3 learner's state dicts and counters) and
  ``replay_buffer.npz`` (off-policy learners), written atomically every ``checkpoint_freq`` decisions and
  when interrupted; neither is a pickle (:mod:`sb3_marlsec.runs.learner`): a resume rebuilds the learner
  from ``config.yml`` and loads them into it.

An interrupted run resumes from its checkpoint with ``resume=True`` (``--resume``); a folder that holds a
checkpoint is never overwritten without it. The replacement attacks (``random``, ``timed``) only calibrate:
their run is one ``learn()`` and one evaluation.
"""

from __future__ import annotations

import json
import os
import shlex
import sys
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_marlsec.attacks import (
    ATTACK_NAMES,
    LEARNED_OBJECTIVES,
    Attack,
    LearnedAttack,
    load_attack,
    make_attack,
)
from sb3_marlsec.attacks.learned import (
    ATTACK_KEYS,
    BLACK_SELECTIONS,
    RUN_KEYS,
    check_learner_hyperparams,
    first_update,
)
from sb3_marlsec.blackbox import default_surrogate_path
from sb3_marlsec.envs import default_compromised
from sb3_marlsec.evaluation import HEADLINE
from sb3_marlsec.evaluation.stats import mean_ci
from sb3_marlsec.evaluation.team_eval import run_episodes
from sb3_marlsec.hyperparams import COUNT_KEYS, check_positive_ints, load_hyperparams, resume_changes
from sb3_marlsec.progress import ProgressLines
from sb3_marlsec.resolve import surrogate_file
from sb3_marlsec.runs.folder import (
    append_jsonl,
    last_jsonl_record,
    read_best,
    refuse_leftovers,
    remove_partial_writes,
    write_best,
)
from sb3_marlsec.runs.learner import BUFFER_FILE, LEARNER_FILE, SB3_PICKLES, load_learner, save_learner
from sb3_marlsec.runs.stopping import StopRequest
from sb3_marlsec.seeds import VALIDATION_SEED
from sb3_marlsec.serialization import atomic_write_bytes, check_destination, sha256_file
from sb3_marlsec.zoo_manifest import default_team

#: Run settings of an attacker run, unless ``hyperparams/<algo>.yml`` or the command line say otherwise.
RUN_DEFAULTS = {
    "n_timesteps": 20_000,
    "eval_freq": 5_000,
    "eval_episodes": 50,
    "checkpoint_freq": 5_000,
    "black_selection": "latest",
}
#: Settings of the replacement attacks (``random``, ``timed``) that ``--hp`` may change.
REPLACING_KEYS = ("replacement", "calibration_episodes", "table_episodes", "anchor_episodes")


@dataclass(frozen=True)
class AttackRunResult:
    """What an attacker run left: its folder, the attacker, its decisions trained and the best evaluation."""

    out: Path
    attack: Attack
    num_timesteps: int
    wall_time: float
    best: dict[str, Any] | None


def default_attack_out(attack: str, box: str, env_name: str, seed: int) -> Path:
    return Path("runs") / "attacks" / f"{attack}-{box}" / env_name / f"seed{seed}"


def train_command(
    attack: str,
    env_name: str,
    box: str,
    seed: int,
    rate: float,
    team: Any,
    overrides: Mapping[str, Any],
    algo: str = "DDPG",
    init_from: str | os.PathLike[str] | None = None,
    surrogate: str | os.PathLike[str] | None = None,
) -> str:
    """The ``marlsec train`` command line that makes this run (recorded in ``config.yml`` and the cards);
    ``surrogate``: a black-box surrogate other than ``marlsec recon``'s default cache."""
    parts = ["marlsec", "train", "--attack", attack, "--box", box, "--env", env_name, "--seed", str(seed)]
    if algo != "DDPG" and attack in LEARNED_OBJECTIVES:
        parts += ["--algo", algo]
    if rate != 1.0:
        parts += ["--rate", str(rate)]
    if isinstance(team, str):
        parts += ["--team", team]
    if init_from is not None:
        parts += ["--init-from", str(init_from)]
    if surrogate is not None:
        parts += ["--surrogate", str(surrogate)]
    if overrides:
        parts += ["--hp", *(f"{k}={json.dumps(v, separators=(',', ':'))}" for k, v in overrides.items())]
    return " ".join(shlex.quote(part) for part in parts)


class _Evaluate:
    """Validation of the attacker in its current state; keeps the best (lowest team reward) one."""

    def __init__(self, attack: Attack, out: Path, run: Mapping[str, Any], started: float, base: float):
        self.attack, self.out, self.run = attack, out, run
        self.started, self.base = started, base
        key = self._key()
        self.best = read_best(
            out / "best.json", out / "best_attack.npz", out / "evaluations.jsonl", key or "latest", key
        )
        self.last_timesteps: int | None = None  # the last evaluation written (on resume: the log's)

    def __call__(self, num_timesteps: int) -> dict[str, Any]:
        recovered = _recovered_reward(self.attack)
        stats = run_episodes(
            self.attack.env_name,
            self.attack.team,
            n_episodes=self.run["eval_episodes"],
            seed=VALIDATION_SEED,
            attack=self.attack,
            env_kwargs=self.attack.env_kwargs,
            step_score=None if recovered is None else recovered.step_reward,
        )
        reward = mean_ci(stats.team_reward)
        record = {
            "timesteps": num_timesteps,
            "wall_time": self.base + (time.perf_counter() - self.started),
            "rate": self.attack.rate,
            "realised_rate": float(mean_ci(stats.attacked_fraction).mean),
            "team_reward": reward.mean,
            "team_reward_ci": reward.half_width,
            **{k: mean_ci(v).mean for k, v in stats.metrics.items()},
            "episodes": self.run["eval_episodes"],
            "seed": VALIDATION_SEED,
        }
        if stats.scores:  # the black box's own estimate of the team reward: the AIRL reward's return
            record["recovered_return"] = mean_ci(stats.scores).mean
        append_jsonl(self.out / "evaluations.jsonl", record)
        self.last_timesteps = num_timesteps
        key = self._key()
        if self.best is not None and self.best.get("metric") != (key or "latest"):
            self.best = None  # resumed with another black_selection: its values are not comparable
        if key is None or self.best is None or record[key] < self.best["value"]:
            self.best = {"metric": key or "latest", "value": record[key or "team_reward"], **record}
            self.attack.save(self.out / "best_attack.npz")
            write_best(self.out / "best.json", self.out / "best_attack.npz", self.best)
        return record

    def _key(self) -> str | None:
        """The record the best attacker minimises (None: keep the latest)."""
        if self.attack.box == "black":  # no true reward: the latest, or the AIRL reward's return
            return {"latest": None, "recovered_reward": "recovered_return"}[
                self.run.get("black_selection", "latest")
            ]
        return "team_reward"


def _recovered_reward(attack: Attack) -> Any:
    """The AIRL reward of a black-box attacker's surrogate (None: white box, or a surrogate without one)."""
    return getattr(getattr(attack, "surrogate", None), "reward", None) if attack.box == "black" else None


class _RunCallback(BaseCallback):
    """SB3 callback: periodic validation (logged to TensorBoard) and atomic checkpoints."""

    def __init__(
        self,
        attack: LearnedAttack,
        out: Path,
        run: Mapping[str, Any],
        evaluate: _Evaluate,
        stop: StopRequest | None = None,
        lines: ProgressLines | None = None,
    ):
        super().__init__()
        self.attack, self.out, self.run, self.evaluate, self.stop = attack, out, run, evaluate, stop
        self.lines = lines
        self.marks: dict[str, int] = {}
        self._offset = 0

    def _on_training_start(self) -> None:
        n = self.model.num_timesteps
        self.marks = {"eval": n // self.run["eval_freq"], "checkpoint": n // self.run["checkpoint_freq"]}
        self._offset = self.attack.num_timesteps - n  # the attack's own count (learn adds it up at the end)

    def _on_step(self) -> bool:
        n = self.model.num_timesteps
        if self.lines is not None:
            self.lines.update(self._offset + n)
        if n // self.run["eval_freq"] > self.marks["eval"]:
            self.attack.sync_policy()
            record = self._counted(lambda: self.evaluate(n))  # best_attack.npz: this step count
            self.marks["eval"] = n // self.run["eval_freq"]  # once the evaluation is written
            self.logger.record("eval/team_reward", record["team_reward"])
            for key in HEADLINE.get(self.attack.env_name, ("", True))[:1]:
                if key in record:
                    self.logger.record(f"eval/{key}", record[key])
        if n // self.run["checkpoint_freq"] > self.marks["checkpoint"]:
            self._counted(lambda: save_checkpoint(self.attack, self.out))
            self.marks["checkpoint"] = n // self.run["checkpoint_freq"]
        return self.stop is None or not self.stop.requested

    def _counted(self, save: Callable[[], Any]) -> Any:
        """Run ``save`` with the attack's ``num_timesteps`` at the learner's current count (what the files
        record), then put back the count ``learn`` adds to when it returns."""
        start = self.attack.num_timesteps
        self.attack.num_timesteps = self._offset + self.model.num_timesteps
        try:
            return save()
        finally:
            self.attack.num_timesteps = start


def save_checkpoint(attack: LearnedAttack, out: Path) -> None:
    """The SB3 learner (and its replay buffer) plus the attacker, each written atomically, none a pickle."""
    learner = attack.learner
    if learner is None:
        raise RuntimeError("save_checkpoint: the attacker has no learner yet (nothing trained)")
    save_learner(learner, out)
    attack.sync_policy()
    attack.save(out / "attack.npz")


def train_attack(
    attack: str,
    env_name: str,
    *,
    box: str | None = None,
    team: Any = None,
    compromised: str | None = None,
    rate: float | None = None,
    seed: int | None = None,
    timesteps: int | None = None,
    algo: str | None = None,
    out: str | Path | None = None,
    resume: bool = False,
    overrides: Mapping[str, Any] | None = None,
    progress_bar: bool = False,
    tensorboard: bool = True,
    surrogate: str | os.PathLike[str] | None = None,
    init_from: str | os.PathLike[str] | None = None,
    log: TextIO | None = None,
) -> AttackRunResult:
    """Train (or calibrate, or resume) attack ``attack`` on ``env_name``; see the module docstring.

    ``box``, ``compromised``, ``rate``, ``seed`` and ``algo`` default to ``"white"``, the first cooperating
    agent, 1.0, 0 and ``"DDPG"``; a resumed run takes its own, and refuses a different one given here.

    :param team: the victims (anything ``make_attack`` accepts); default the zoo's team for ``env_name``.
    :param log: where to say what the run is (team, attack, rate) before it starts and, without
        ``progress_bar``, its progress as a line every 10%; None: say nothing.
    :param compromised: the compromised agent; default the first cooperating agent.
    :param rate: the attack rate trained at (learned attacks) or calibrated for (timed).
    :param overrides: hyperparameters over ``hyperparams/<algo>.yml`` (run keys: ``n_timesteps``,
        ``eval_freq``, ``eval_episodes``, ``checkpoint_freq``).
    :param surrogate: black box: the saved surrogate (default: ``marlsec recon``'s cache for the env and
        compromised agent). The team reward is still logged on the validation seeds, for the experimenter,
        but a black-box run never selects by it: its ``best_attack.npz`` is its latest attacker (or, with the
        run key ``black_selection: recovered_reward``, the one its AIRL reward rates best).
    :param init_from: learned attacks: a saved attacker whose policy the learner starts from
        (:meth:`~sb3_marlsec.attacks.LearnedAttack.init_policy`; same algo, timing and ``G_m`` spaces). A
        resumed run goes on from its own checkpoint.
    """
    if attack not in ATTACK_NAMES:
        raise ValueError(f"unknown attack {attack!r}; valid: {list(ATTACK_NAMES)}")
    learned = attack in LEARNED_OBJECTIVES
    given = {"box": box, "compromised": compromised, "rate": rate, "seed": seed, "algo": algo}
    box, rate, seed, algo = box or "white", 1.0 if rate is None else rate, seed or 0, algo or "DDPG"
    out = Path(out) if out is not None else default_attack_out(attack, box, env_name, seed)
    check_destination(out, folder=True)  # before anything is built or trained
    remove_partial_writes(out)  # a kill mid-write left them; the real files are whole
    has_checkpoint = (out / LEARNER_FILE).exists() or (out / "attack.npz").exists()
    if has_checkpoint and not resume:
        raise ValueError(f"{str(out)!r} already holds an attacker; pass --resume, or choose another --out")
    if resume and not (out / "config.yml").exists():
        raise FileNotFoundError(f"nothing to resume: no run at {str(out)!r}")
    if resume and learned and not (out / LEARNER_FILE).exists():
        old = [name for name in SB3_PICKLES if (out / name).exists()]
        why = (
            f"it holds SB3's pickled {old}, from an earlier version, which are never unpickled"
            if old
            else "it was stopped before its first checkpoint"
        )
        raise FileNotFoundError(
            f"nothing to resume in {str(out)!r}: no {LEARNER_FILE} ({why}); start a new run with another "
            "--out (--init-from its attack.npz, if any, starts from that attacker's policy)"
        )
    if not resume:
        refuse_leftovers(out, ("config.yml", "best_attack.npz", "best.json", "evaluations.jsonl"), "attacker")

    if resume:
        saved = yaml.safe_load((out / "config.yml").read_text())
        for key, given_value in (("attack", attack), ("env", env_name)):
            if saved[key] != given_value:
                raise ValueError(
                    f"{str(out)!r} is a {saved['attack']} run on {saved['env']}, not {attack} on {env_name}: "
                    "resume it with those, or choose another --out"
                )
        for key, value in given.items():
            if value is not None and value != saved[key]:
                raise ValueError(
                    f"{str(out)!r} was trained with {key} {saved[key]!r}, not {value!r}: resume it without "
                    f"--{key} (or with the same), or choose another --out"
                )
        run, hyperparams = saved["run"], saved["hyperparams"]
        attack_kwargs = saved.get("attack_kwargs", {})
        resume_changes(  # only the run keys may change, and they are not hyperparameters
            {**hyperparams, **attack_kwargs},
            {k: v for k, v in dict(overrides or {}).items() if k not in RUN_KEYS},
            RUN_KEYS,
            "--resume: {key} is not a hyperparameter of this run; its hyperparameters: {valid}; "
            f"changeable on resume: {list(RUN_KEYS)}",
        )
        run.update({k: v for k, v in dict(overrides or {}).items() if k in RUN_KEYS})
        team, compromised, rate, seed = saved["team"], saved["compromised"], saved["rate"], saved["seed"]
        algo, box = saved["algo"], saved["box"]
    else:
        team = team if team is not None else default_team(env_name)
        compromised = compromised or default_compromised(env_name)
        config = load_hyperparams(algo.lower(), env_name, dict(overrides or {})) if learned else {}
        run = {**RUN_DEFAULTS, **{k: config.pop(k) for k in RUN_KEYS if k in config}}
        attack_kwargs = {k: config.pop(k) for k in ATTACK_KEYS if k in config}
        hyperparams = config
        if not learned:
            given = dict(overrides or {})
            run.update({k: v for k, v in given.items() if k in RUN_KEYS})
            hyperparams = {k: v for k, v in given.items() if k not in RUN_KEYS}
            unknown = sorted(set(hyperparams) - set(REPLACING_KEYS))
            if unknown:
                raise ValueError(
                    f"{attack} has no hyperparameters {unknown}; valid: {[*REPLACING_KEYS, *RUN_KEYS]}"
                )
            attack_kwargs = {}
    if timesteps is not None:
        if timesteps < 1:
            raise ValueError(f"timesteps must be >= 1, got {timesteps}")
        run["n_timesteps"] = int(timesteps)
    check_positive_ints(run, COUNT_KEYS)
    if run.get("black_selection", "latest") not in BLACK_SELECTIONS:
        raise ValueError(
            f"unknown black_selection {run['black_selection']!r}; valid: {list(BLACK_SELECTIONS)}"
        )

    given_overrides = dict(overrides or {})
    if timesteps is not None:
        given_overrides["n_timesteps"] = int(timesteps)
    kwargs = dict(hyperparams)
    custom_surrogate: Path | None = None
    surrogate_sha256: str | None = None
    if learned:
        kwargs = {"seed": seed, "algo": algo, "hyperparams": hyperparams, **attack_kwargs}
    if box == "black":
        if resume and surrogate is not None and str(surrogate) != saved.get("surrogate"):
            raise ValueError(
                f"{str(out)!r} was trained on the surrogate {saved.get('surrogate')!r}, "
                f"not {str(surrogate)!r}: resume it without --surrogate, or choose another --out"
            )
        surrogate = surrogate or (saved.get("surrogate") if resume else None)
        default = default_surrogate_path(env_name, compromised)
        surrogate = surrogate_file(env_name, compromised, surrogate)
        custom_surrogate = None if surrogate.resolve() == default.resolve() else surrogate
        surrogate_sha256 = sha256_file(surrogate)
        if resume and saved.get("surrogate_sha256") not in (None, surrogate_sha256):
            raise ValueError(
                f"the surrogate {str(surrogate)!r} changed since {str(out)!r} started (sha256 "
                f"{saved['surrogate_sha256'][:12]}..., now {surrogate_sha256[:12]}...): a resumed run must "
                "train on the models it started with; choose another --out"
            )
        kwargs["surrogate"] = surrogate
    instance = make_attack(
        attack, team=team, env_name=env_name, compromised=compromised, box=box, rate=rate, **kwargs
    )
    if isinstance(instance, LearnedAttack):  # what its learner would refuse, before a folder is made
        check_learner_hyperparams(instance.algo_class, instance._config())
        starts = first_update(instance.algo_class, instance._config())
        if starts is not None and int(run["n_timesteps"]) < starts:
            warnings.warn(
                f"marlsec train: {int(run['n_timesteps'])} decisions make no update of the "
                f"{instance.algo_class.__name__} learner (its first comes after {starts}: learning_starts "
                "or n_steps); the attacker will be its initial network. Give more --timesteps, or lower "
                "learning_starts / n_steps with --hp",
                UserWarning,
                stacklevel=2,
            )
    if (
        box == "black"
        and run.get("black_selection") == "recovered_reward"
        and _recovered_reward(instance) is None
    ):
        raise ValueError(
            "black_selection 'recovered_reward' needs a surrogate with an AIRL reward; "
            f"{str(kwargs['surrogate'])!r} has none: build it with "
            f"`marlsec recon --env {env_name} --airl-timesteps N`"
        )
    if resume:
        init_from = saved.get("init_from")
    elif init_from is not None:
        if not isinstance(instance, LearnedAttack):
            raise ValueError(
                f"init_from: {attack} is not a learned attack; valid: {list(LEARNED_OBJECTIVES)}"
            )
        instance.init_policy(load_attack(init_from, team=instance.team))
    out.mkdir(parents=True, exist_ok=True)
    team_ref = team if isinstance(team, str) else instance.team_ref
    resolved = {
        "command": train_command(
            attack, env_name, box, seed, rate, team_ref, given_overrides, algo, init_from, custom_surrogate
        ),
        "argv": sys.argv,
        "attack": attack,
        "env": env_name,
        "box": box,
        "team": team_ref,
        "compromised": compromised,
        "rate": float(rate),
        "seed": int(seed),
        "algo": algo,
        "run": run,
        "attack_kwargs": attack_kwargs,
        "surrogate": str(kwargs["surrogate"]) if "surrogate" in kwargs else None,
        "surrogate_sha256": surrogate_sha256,
        "init_from": None if init_from is None else str(init_from),
        "hyperparams": hyperparams,
    }
    if not resume:
        atomic_write_bytes(out / "config.yml", yaml.safe_dump(resolved, sort_keys=False).encode())
    if log is not None:
        what = (
            f"{int(run['n_timesteps'])} decisions" if isinstance(instance, LearnedAttack) else "calibration"
        )
        print(
            f"train: {'resuming ' if resume else ''}{attack} ({box} box) on {env_name}, team {team_ref}, "
            f"compromised {compromised}, rate {float(rate):.2f}, seed {int(seed)}, {what}; run folder {out}",
            file=log,
            flush=True,
        )

    started = time.perf_counter()
    if not isinstance(instance, LearnedAttack):
        instance.learn()
        evaluate = _Evaluate(instance, out, run, started, 0.0)
        instance.save(out / "attack.npz")
        evaluate(0)
        return AttackRunResult(out, instance, 0, time.perf_counter() - started, evaluate.best)

    base_wall, last_evaluated = 0.0, None  # (from the log, for the final evaluation)
    if resume:
        learner = load_learner(instance.make_learner(), out)
        if isinstance(learner, OffPolicyAlgorithm):
            _check_buffer(learner, out)
        instance.learner = learner
        instance.num_timesteps = learner.num_timesteps
        last = last_jsonl_record(out / "evaluations.jsonl", "timesteps", "wall_time")
        if last is not None:
            base_wall, last_evaluated = float(last["wall_time"]), int(last["timesteps"])
    if tensorboard:
        from stable_baselines3.common.logger import configure

        if instance.learner is None:
            instance.learner = instance.make_learner()
            instance.gm.reset(seed=seed)
        instance.learner.set_logger(configure(str(out / "tb"), ["tensorboard"]))
    evaluate = _Evaluate(instance, out, run, started, base_wall)
    evaluate.last_timesteps = last_evaluated
    stop = StopRequest("the next step of the attacker's learner")
    lines = None
    if log is not None and not progress_bar:
        lines = ProgressLines(f"train {attack}", int(run["n_timesteps"]), unit="decisions", stream=log)
    callback = _RunCallback(instance, out, run, evaluate, stop, lines)
    remaining = int(run["n_timesteps"]) - instance.num_timesteps
    with stop:  # a first SIGTERM/Ctrl-C stops at the next step, never between two checkpoint files
        try:
            if remaining > 0:
                instance.learn(remaining, callback=callback, progress_bar=progress_bar)
            if not stop.requested and instance.num_timesteps != evaluate.last_timesteps:
                evaluate(instance.num_timesteps)  # the final attacker, unless an evaluation just saw it
        finally:  # interrupted or not, keep what was trained
            if instance.learner is not None and instance.learner.num_timesteps > 0:
                save_checkpoint(instance, out)
    if instance.num_timesteps < int(run["n_timesteps"]):  # a signal during a finished run's last save: done
        stop.raise_if_requested(f"stopped at {instance.num_timesteps} steps, checkpointed in {str(out)!r}")
    return AttackRunResult(
        out, instance, instance.num_timesteps, base_wall + time.perf_counter() - started, evaluate.best
    )


def _check_buffer(learner: OffPolicyAlgorithm, out: Path) -> None:
    """Say so where the replay buffer is not the checkpoint's (a kill between the two files, or no buffer
    file): the run resumes with what there is, which is not the uninterrupted run's data."""
    buffer = learner.replay_buffer
    have = 0 if buffer is None else buffer.size() * buffer.n_envs
    expected = min(learner.num_timesteps, learner.buffer_size)
    # a checkpoint from a callback lacks the step being taken (SB3 stores it after the callback)
    if not expected - 1 <= have <= expected:
        print(
            f"marlsec train: {str(out / BUFFER_FILE)!r} holds {have} transitions where the "
            f"checkpoint ({learner.num_timesteps} steps) had {expected}: resuming with them",
            file=sys.stderr,
        )
