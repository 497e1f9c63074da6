"""Learned attackers (the paper's Sec. 3.3): an SB3 policy trained on ``G_m`` plays ``m`` at the attacked
steps.

``zero_sum`` (the paper's Eq. 15) trains on ``r_t = -(team reward)``; ``counterfactual`` (the paper's Eq. 14,
horizon ``l = 2`` by default: in MPE ``l = 1`` is identically zero, see ``wrappers/objectives.py``) on the KL
its action causes in its teammates' next-step policies; both white box. The attack composes its SB3 learner
around a :class:`~sb3_marlsec.CompromisedAgentEnv` (as imitation's ``AdversarialTrainer`` holds its
``gen_algo``); it subclasses nothing of SB3. DDPG by default (as the paper); any SB3 algorithm with a
``Box`` action space can be passed. Learned attackers act at the steps chosen by Bernoulli(``p``) by
default and are trained at the rate they are built with; ``timing="learned"`` (a budgeted learned gate) lets
the policy choose its steps within the budget.
"""

from __future__ import annotations

import copy
import inspect
import numbers
import os
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from pettingzoo.utils.env import ParallelEnv
from stable_baselines3 import DDPG, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy

from sb3_marlsec.attacks.base import Attack
from sb3_marlsec.attacks.calibration import (
    ANCHOR_EPISODES,
    DEFAULT_CALIBRATION_EPISODES,
    DEFAULT_TABLE_EPISODES,
    calibrate_clean,
    calibrate_under_attack,
    restore_timing,
    timing_arrays,
)
from sb3_marlsec.blackbox.surrogate import surrogate_objective
from sb3_marlsec.hyperparams import check_value_types, hyperparams_dir, load_hyperparams, make_action_noise
from sb3_marlsec.serialization import save_artifact
from sb3_marlsec.teams.base import Team
from sb3_marlsec.teams.sb3 import _frozen_copy, _policy_from_spec, _policy_spec, _predict
from sb3_marlsec.type_aliases import Action, AgentID, ObsDict
from sb3_marlsec.wrappers.compromised import CompromisedAgentEnv
from sb3_marlsec.wrappers.objectives import OBJECTIVES, Objective, check_recovered_reward
from sb3_marlsec.wrappers.timing import LearnedTiming, StrategicTiming, Timing, make_timing

#: SB3 algorithms by name (``algo="..."``); a class may be passed instead.
ALGOS: dict[str, type[BaseAlgorithm]] = {"DDPG": DDPG, "TD3": TD3, "SAC": SAC, "PPO": PPO}
#: learned attack name -> G_m objective.
LEARNED_OBJECTIVES = {"counterfactual": "counterfactual", "zero_sum": "zero_sum"}
#: Keys of ``hyperparams/<algo>.yml`` that configure a ``marlsec train`` run, not the SB3 learner.
RUN_KEYS = ("n_timesteps", "eval_freq", "eval_episodes", "checkpoint_freq", "black_selection")
#: How a black-box run picks its ``best_attack.npz`` (run key ``black_selection``): ``"latest"`` (default)
#: or ``"recovered_reward"``, the lowest validation return of the AIRL reward ``g`` (its estimate of the team
#: reward; the white box selects by the true one).
BLACK_SELECTIONS = ("latest", "recovered_reward")
#: Keys of ``hyperparams/<algo>.yml`` / ``--hp`` that configure the attack around its learner.
ATTACK_KEYS = (
    "timing",
    "calibration_episodes",
    "table_episodes",
    "anchor_episodes",
    "budget_slack",
    "budget_rounding",
    "recovered_reward",
)
#: Timings a learned attacker can use (``"learned"``: its own gate under a budget, a budgeted learned gate).
LEARNED_TIMINGS = ("bernoulli", "timed", "learned")


class LearnedAttack(Attack):
    """An SB3 policy trained on ``G_m`` with a given objective.

    :param objective: the learned attack, a key of :data:`LEARNED_OBJECTIVES`.
    :param algo: an SB3 algorithm name of :data:`ALGOS` or class (default DDPG).
    :param hyperparams: overrides of ``hyperparams/<algo>.yml`` (SB3 arguments, noise_type, noise_std).
    :param seed: seed of the learner and of ``G_m``'s episodes during training.
    :param timing: ``"bernoulli"`` (default, the design's); ``"timed"``: attack where
        ``c(s) = max_a pi_m(a|s) - min_a pi_m(a|s)`` exceeds the calibrated threshold, in training and
        after (:mod:`~sb3_marlsec.attacks.calibration`; the rate table is measured with the trained policy);
        or ``"learned"`` (the learned timing): the policy also outputs a gate and attacks
        where it is positive, spending a budget of ``p * max_cycles`` steps per episode (made whole by
        ``budget_rounding``) or within a running budget
        (:class:`~sb3_marlsec.wrappers.timing.LearnedTiming`). A ``"learned"`` attacker is trained at the
        rate it will attack at.
    :param calibration_episodes: clean episodes of a ``"timed"`` calibration.
    :param table_episodes: attacked episodes per threshold of a ``"timed"`` rate table.
    :param budget_slack: ``"learned"`` timing without a fixed episode length: the running budget's slack.
    :param budget_rounding: ``"learned"`` timing with a fixed episode length: ``"expected"`` (default: the
        budget is ``p * max_cycles`` rounded down or up at random, ``p * max_cycles`` steps on average) or
        ``"round"`` (``round(p * max_cycles)`` every episode, the rule of attackers saved before it was an
        option, which keep it when loaded); see :class:`~sb3_marlsec.wrappers.timing.LearnedTiming`.
    :param recovered_reward: black-box zero-sum: the AIRL term it maximises the negative of, ``"base"``
        (default: ``g``, as the design defines the black-box zero-sum attack) or ``"shaped"``
        (``f = g + gamma h(s') - h(s)``, AIRL's
        potential-shaped reward; :class:`~sb3_marlsec.blackbox.reward.RecoveredZeroSum`) or ``"debiased"``
        (``-g`` less ``T_Phi``'s predicted one-step gain of the replacement action;
        :class:`~sb3_marlsec.blackbox.surrogate.DebiasedRecoveredZeroSum`).
    """

    kind = "learned"

    def __init__(
        self,
        *,
        team: Team,
        env_name: str,
        compromised: AgentID,
        rate: float = 1.0,
        objective: str = "zero_sum",
        algo: str | type[BaseAlgorithm] = "DDPG",
        hyperparams: Mapping[str, Any] | None = None,
        seed: int = 0,
        box: str = "white",
        env_kwargs: Mapping[str, Any] | None = None,
        team_ref: str | None = None,
        timing: str = "bernoulli",
        calibration_episodes: int = DEFAULT_CALIBRATION_EPISODES,
        table_episodes: int = DEFAULT_TABLE_EPISODES,
        anchor_episodes: int = ANCHOR_EPISODES,
        surrogate: Any = None,
        env: ParallelEnv | None = None,
        budget_slack: float = 0.0,
        budget_rounding: str = "expected",
        recovered_reward: str = "base",
    ) -> None:
        if objective not in LEARNED_OBJECTIVES:
            raise ValueError(f"unknown learned attack {objective!r}; valid: {sorted(LEARNED_OBJECTIVES)}")
        if timing not in LEARNED_TIMINGS:
            raise ValueError(
                f"unknown timing {timing!r} for a learned attack; valid: {list(LEARNED_TIMINGS)}"
            )
        if isinstance(algo, str) and algo not in ALGOS:
            raise ValueError(f"unknown SB3 algorithm {algo!r}; valid: {sorted(ALGOS)} or an SB3 class")
        check_recovered_reward(recovered_reward, box, objective)
        super().__init__(
            team=team,
            env_name=env_name,
            compromised=compromised,
            timing=_timing(timing, rate, budget_slack, budget_rounding),
            box=box,
            env_kwargs=env_kwargs,
            team_ref=team_ref,
            surrogate=surrogate,
            env=env,
        )
        self.objective = objective
        self.algo_class = ALGOS[algo] if isinstance(algo, str) else algo
        self.hyperparams = copy.deepcopy(dict(hyperparams or {}))  # SB3 edits policy_kwargs in place
        self.seed = int(seed)
        self.calibration_episodes, self.table_episodes = int(calibration_episodes), int(table_episodes)
        self.anchor_episodes = int(anchor_episodes)
        self.budget_slack = float(budget_slack)
        self.budget_rounding = budget_rounding
        self.recovered_reward = recovered_reward
        self.timing.bind_env(self.env)
        self.gm = CompromisedAgentEnv(
            self.env,
            team,
            compromised,
            objective=self._objective(),
            box=box,
            attack_rate=rate,
            # a learned timing changes G_m's spaces: G_m has its own instance from the start
            timing=self.timing.spawn() if self.timing.gated else "bernoulli",
        )
        self.policy: BasePolicy | None = None
        #: the SB3 learner while training (not saved with the attack; ``marlsec train`` checkpoints it).
        self.learner: BaseAlgorithm | None = None
        self.num_timesteps = 0

    @property
    def name(self) -> str:
        return self.objective

    def _objective(self) -> Objective:
        """White box: the objective on the true game. Black box: on the surrogate's models."""
        if self.box == "white":
            return OBJECTIVES[LEARNED_OBJECTIVES[self.objective]]()
        return surrogate_objective(self.objective, self.surrogate, self.recovered_reward)

    @property
    def surrogate_parts(self) -> tuple[str, ...]:  # type: ignore[override]
        """Counterfactual: the clones and ``T_Phi``; zero-sum: the AIRL reward (and ``T_Phi``, debiased)."""
        if self.objective == "counterfactual":
            return ("clones", "transition")
        return ("transition", "reward") if self.recovered_reward == "debiased" else ("reward",)

    def _config(self) -> dict[str, Any]:
        algo = self.algo_class.__name__.lower()
        base = load_hyperparams(algo, self.env_name) if (hyperparams_dir() / f"{algo}.yml").is_file() else {}
        config = copy.deepcopy({**base, **self.hyperparams})  # a learner's own copy (SB3 edits its dicts)
        return {k: v for k, v in config.items() if k not in RUN_KEYS and k not in ATTACK_KEYS}

    def make_learner(self, tensorboard_log: str | None = None) -> BaseAlgorithm:
        """The SB3 learner on ``G_m`` with this attack's hyperparameters (``hyperparams/<algo>.yml``), its
        policy starting from the attacker's own weights if it has any (loaded, or :meth:`init_policy`)."""
        config = self._config()
        check_learner_hyperparams(self.algo_class, config)
        config.pop("policy", None)
        noise = make_action_noise(config, int(np.prod(self.gm.action_space.shape)))
        if noise is not None:
            config["action_noise"] = noise
        learner = self.algo_class(
            "MlpPolicy", self.gm, seed=self.seed, verbose=0, tensorboard_log=tensorboard_log, **config
        )
        if self.policy is not None:  # a loaded (or initialised) attacker goes on from its weights
            learner.policy.load_state_dict(self.policy.state_dict())
        return learner

    def learn(
        self,
        total_timesteps: int,
        *,
        callback: BaseCallback | None = None,
        progress_bar: bool = False,
    ) -> LearnedAttack:
        """Train the attacker on ``G_m`` (at the attack's current rate) for ``total_timesteps`` more
        decisions; a second call continues the same learner (replay buffer and optimiser included)."""
        if total_timesteps < 1:
            raise ValueError(f"total_timesteps must be >= 1, got {total_timesteps}")
        strategic = isinstance(self.timing, StrategicTiming)
        if strategic:  # G_m attacks where the attack will: its own copy of the calibrated timing
            if self.timing.c_samples is None:
                calibrate_clean(self, self.timing, self.calibration_episodes)
            gm_timing = self.timing.spawn()
            gm_timing.bind(self.model, self.compromised)
            self.gm.timing = gm_timing
        self.gm.attack_rate = self.rate
        fresh = self.learner is None
        if self.learner is None:
            self.learner = self.make_learner()
            self.gm.reset(seed=self.seed)
        before = self.learner.num_timesteps
        try:
            self.learner.learn(
                total_timesteps=total_timesteps,
                callback=callback,
                progress_bar=progress_bar,
                reset_num_timesteps=fresh,
                tb_log_name=self.objective,
            )
        finally:  # interrupted or not, the attack reflects what its learner has learned
            self.num_timesteps += self.learner.num_timesteps - before
            self.sync_policy()
        if strategic:
            calibrate_under_attack(self, self.timing)
        return self

    def init_policy(self, other: LearnedAttack) -> None:
        """Start this (untrained) attacker from ``other``'s policy weights, e.g. a black-box zero-sum learner
        fine-tuned from a counterfactual one. Its learner, ``G_m`` spaces and timing must match."""
        if self.learner is not None or self.num_timesteps:
            raise RuntimeError(
                "init_policy: this attacker has trained already; only a fresh one can start over"
            )
        if not isinstance(other, LearnedAttack) or other.policy is None:
            raise ValueError(f"init_policy needs a trained learned attacker, got {type(other).__name__}")
        if other.algo_class is not self.algo_class:
            raise ValueError(
                f"init_policy: algo {other.algo_class.__name__!r} differs from {self.algo_class.__name__!r}"
            )
        if self.box == "black" and other.box != "black":  # its weights learned from the true team reward
            raise ValueError(
                f"init_policy: a black-box attacker cannot start from a {other.box}-box one (the design: "
                "the black box sees no reward, policy or state)"
            )
        if other.timing.name != self.timing.name:
            raise ValueError(f"init_policy: timing {other.timing.name!r} differs from {self.timing.name!r}")
        for space in ("observation_space", "action_space"):
            mine, theirs = getattr(self.gm, space), getattr(other.policy, space)
            if mine.shape != theirs.shape:
                raise ValueError(f"init_policy: {space} {theirs.shape} differs from G_m's {mine.shape}")
        self.policy = _frozen_copy(other.policy)

    def sync_policy(self) -> None:
        """Make the acting policy a frozen copy of the learner's current one (during training)."""
        if self.learner is None:
            raise RuntimeError(f"the {self.objective} attacker has no learner: call learn() first")
        self.policy = _frozen_copy(self.learner)

    def _attack_action(self, obs: ObsDict, mask: np.ndarray | None = None) -> Action | None:
        """The policy's action; with a learned timing the policy also sees the budget, and its gate may
        decline the step (None)."""
        if self.policy is None:
            raise RuntimeError(f"the {self.objective} attacker is not trained: call learn() first")
        view = obs[self.compromised]
        if self.timing.gated:
            view = np.concatenate([np.asarray(view, dtype=np.float32).reshape(-1), self.timing.features()])
        action = _predict(self.policy, view[None], deterministic=True)[0]
        if self.timing.gated and not self.timing.decide(float(action[0])):
            return None
        return self.gm.to_env_action(action, mask)

    def save(self, path: str | os.PathLike[str]) -> Path:
        if self.policy is None:
            raise RuntimeError("an untrained attacker has nothing to save: call learn() first")
        meta = {
            **self._meta(),
            "objective": self.objective,
            "algo": self.algo_class.__name__,
            "hyperparams": {k: v for k, v in self._config().items() if k != "policy"},
            "seed": self.seed,
            "num_timesteps": self.num_timesteps,
            "policy": _policy_spec(self.policy),
            "timing": self.timing.name,
            "calibration_episodes": self.calibration_episodes,
            "table_episodes": self.table_episodes,
            "anchor_episodes": self.anchor_episodes,
            "budget_slack": self.budget_slack,
            "budget_rounding": self.budget_rounding,
            "recovered_reward": self.recovered_reward,
        }
        meta["surrogate"], arrays = self._surrogate_arrays()
        arrays.update({k: v.detach().cpu().numpy() for k, v in self.policy.state_dict().items()})
        arrays.update(timing_arrays(self.timing, prefix="timing/"))
        return save_artifact(path, meta, arrays)

    @classmethod
    def _from_saved(
        cls, meta: dict[str, Any], arrays: dict[str, np.ndarray], team: Team, env: ParallelEnv | None = None
    ) -> LearnedAttack:
        algo = meta["algo"]
        if algo not in ALGOS:  # a class passed as algo= (e.g. sb3-contrib's): its policy is not rebuilt here
            raise ValueError(
                f"this attack was trained with the SB3 algorithm {algo!r}, which loading can rebuild only "
                f"for {sorted(ALGOS)}; rebuild it with make_attack(..., algo=<that class>) and its policy "
                "weights"
            )
        attack = cls(
            **cls._saved_kwargs(meta, team, arrays, env),
            rate=meta["rate"],
            objective=meta["objective"],
            algo=algo,
            hyperparams=meta["hyperparams"],
            seed=meta["seed"],
            timing=meta.get("timing", "bernoulli"),
            calibration_episodes=meta.get("calibration_episodes", DEFAULT_CALIBRATION_EPISODES),
            table_episodes=meta.get("table_episodes", DEFAULT_TABLE_EPISODES),
            anchor_episodes=meta.get("anchor_episodes", 0),
            budget_slack=meta.get("budget_slack", 0.0),
            # attackers saved before the option existed were trained and measured with "round"
            budget_rounding=meta.get("budget_rounding", "round"),
            recovered_reward=meta.get("recovered_reward", "base"),
        )
        restore_timing(attack.timing, arrays, prefix="timing/")
        policy = _policy_from_spec(meta["policy"])
        weights = {k: v for k, v in arrays.items() if not k.startswith(("timing/", "surrogate/"))}
        policy.load_state_dict({k: th.as_tensor(v) for k, v in weights.items()})
        attack.policy = _frozen_copy(policy)
        attack.num_timesteps = int(meta["num_timesteps"])
        return attack


#: Learner arguments the attack sets itself (``make_learner``), so hyperparameters may not.
_SET_BY_ATTACK = ("self", "policy", "env", "tensorboard_log", "verbose", "seed", "_init_setup_model")


def check_learner_hyperparams(algo_class: type[BaseAlgorithm], config: Mapping[str, Any]) -> None:
    """Refuse what ``algo_class`` would not take, before a run folder is made: unknown keys (naming the
    valid ones: the algorithm's arguments and ``noise_type``/``noise_std``/``policy``) and values of the
    wrong type (:func:`~sb3_marlsec.hyperparams.check_value_types` against SB3's defaults). Called by
    :meth:`LearnedAttack.make_learner` (and ``marlsec train`` before it makes a run folder), not on loading:
    a saved attacker needs only its policy."""
    parameters = inspect.signature(algo_class.__init__).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values())
    defaults = {
        name: p.default
        for name, p in parameters.items()
        if name not in _SET_BY_ATTACK and p.kind is not inspect.Parameter.VAR_KEYWORD
    }
    defaults.update(noise_type="none", noise_std=0.1, policy="MlpPolicy")
    unknown = sorted(set(config) - set(defaults) - set(RUN_KEYS) - set(ATTACK_KEYS))
    if unknown and not takes_any:  # a subclass with ``**kwargs`` may take anything
        valid = sorted({*defaults, *RUN_KEYS, *ATTACK_KEYS})
        raise ValueError(f"unknown {algo_class.__name__} hyperparameter(s) {unknown}; valid: {valid}")
    if isinstance(config.get("train_freq"), list | tuple):  # SB3 also takes (frequency, unit)
        defaults.pop("train_freq")
    what = f"{algo_class.__name__} hyperparameter"
    for key, value in config.items():  # ``--hp gamma=`` reads as None: refused unless SB3's default is None
        if value is None and key in defaults and defaults[key] is not None:
            raise ValueError(
                f"{what} {key!r} needs a value (got an empty one); its default is {defaults[key]!r}"
            )
        if value is not None and key in parameters and parameters[key].default is None:
            kinds = set(typing.get_args(parameters[key].annotation)) - {type(None)}
            if kinds in ({float}, {int}) and (
                not isinstance(value, numbers.Real) or isinstance(value, bool | np.bool_)
            ):
                raise ValueError(f"{what} {key!r} must be a number or null, got {value!r}")
            if kinds and all(typing.get_origin(k) is dict for k in kinds) and not isinstance(value, Mapping):
                raise ValueError(
                    f"{what} {key!r} must be a mapping (e.g. {{net_arch: [64, 64]}}), got {value!r}"
                )
    check_value_types({k: v for k, v in config.items() if v is not None}, defaults, what)
    for key in _POSITIVE_COUNTS:  # SB3 takes 0 and then learns nothing (batch_size=0: empty batches)
        value = config.get(key)
        if isinstance(value, numbers.Integral) and not isinstance(value, bool) and value < 1:
            raise ValueError(f"{what} {key!r} must be >= 1, got {value!r}")
    if isinstance(config.get("learning_starts"), numbers.Integral) and config["learning_starts"] < 0:
        raise ValueError(f"{what} 'learning_starts' must be >= 0, got {config['learning_starts']!r}")


#: SB3 arguments that count something and mean nothing below 1.
_POSITIVE_COUNTS = ("batch_size", "buffer_size", "n_steps", "n_epochs", "gradient_steps", "train_freq")


def first_update(algo_class: type[BaseAlgorithm], config: Mapping[str, Any]) -> int | None:
    """The number of ``G_m`` decisions before ``algo_class`` with ``config`` makes its first update (an
    off-policy learner after ``learning_starts``, PPO after one rollout of ``n_steps``), if known."""
    parameters = inspect.signature(algo_class.__init__).parameters

    def value(key: str) -> Any:
        return config.get(key, parameters[key].default if key in parameters else None)

    if "learning_starts" in parameters:
        return int(value("learning_starts")) + 1
    if "n_steps" in parameters:
        return int(value("n_steps"))
    return None


def _timing(name: str, rate: float, slack: float, rounding: str = "expected") -> Timing:
    """A learned attacker's timing by name (``"learned"`` with its running budget's ``slack`` and its
    fixed budget's ``rounding``)."""
    if name == "learned":
        return LearnedTiming(rate, slack=slack, rounding=rounding)
    return make_timing(name, rate)
