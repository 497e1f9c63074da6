"""SMAC's ``3m`` battle (Rashid et al. 2018; Samvelyan et al. 2019) on JaxMARL's SMAX, as a PettingZoo env.

The paper's StarCraft row is SMAC ``3m``: three marines against three built-in-AI marines. StarCraft II
cannot be installed here, so ``smax_3m`` runs SMAX (Rutherford et al. 2023, JaxMARL 0.2.0), an SC2-free
re-implementation in JAX with SMAX's heuristic enemy in place of the SC2 AI. **SMAX numbers are not SMAC
numbers** (other unit dynamics, other enemy, 100-step episodes where SMAC's ``3m`` has 60); say so next to
every ``smax_3m`` result.

Game facts read from ``jaxmarl/environments/smax`` (0.2.0), which this adapter keeps:

- allies ``ally_0..2``; actions ``Discrete(8)``: 0-3 move (north, east, south, west), 4 stop, 5-7 shoot
  enemy 0-2. A live unit may always move or stop and may shoot a live enemy within range; a dead unit's
  only available action is stop.
- one env step is 8 world steps of 1/16 s; the episode ends after ``max_steps`` env steps (SMAX's default
  100). JaxMARL 0.2.0 tests its limit against the step counter before incrementing it, so a raw SMAX
  episode runs ``max_steps + 1`` steps; here it runs exactly ``max_steps``.
- the battle is over when one side is wiped out; SMAX pays its win bonus only when every enemy is dead
  **and** an ally is alive (both sides dying in the same step is a draw). ``battle_won`` is that test.
- rewards: every ally gets the same team reward (enemy health lost / enemy count, +1 on a win); SMAX pays
  dead units too, but here, as in PettingZoo, only the agents still in the battle at a step receive it.

The JAX side is jit-compiled once per configuration and process (a module cache shared by every env and
:class:`~sb3_marlsec.envs.smax_vector.SMAXVectorEnv`); numpy goes in and comes out.
"""

from __future__ import annotations

import functools
import io
import math
import sys
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

#: What to install when JAX or JaxMARL is missing.
MISSING_EXTRA = (
    "smax_3m needs the optional SMAX dependencies (jax, jaxmarl); install them with: "
    'pip install "sb3_marlsec[smax]"'
)


def _import_backend() -> tuple[Any, Any, Any, Any]:
    """Import jax and SMAX. JaxMARL 0.2.0's package import prints to stdout and, in its MABrax module,
    rebinds ``sys.stdout``/``sys.stderr`` to the process's original streams (breaking any capture such
    as pytest's), so the streams are saved and put back and the prints are swallowed."""
    saved = sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__
    sink = io.StringIO()
    try:
        sys.stdout = sys.__stdout__ = sink
        import jax
        import jax.numpy as jnp
        from jaxmarl.environments.smax import HeuristicEnemySMAX, map_name_to_scenario
    except ImportError as exc:
        raise ImportError(MISSING_EXTRA) from exc
    finally:
        sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__ = saved
    return jax, jnp, HeuristicEnemySMAX, map_name_to_scenario


jax, jnp, HeuristicEnemySMAX, map_name_to_scenario = _import_backend()

#: sb3_marlsec name -> SMAX map name.
SMAX_MAPS: dict[str, str] = {"smax_3m": "3m"}
#: Keywords :func:`make_smax` accepts.
SMAX_KWARGS: tuple[str, ...] = (
    "seed",
    "render_mode",
    "max_steps",
    "enemy_shoots",
    "attack_mode",
    "invalid_action",
)
INVALID_ACTION_MODES: tuple[str, ...] = ("raise", "ignore")
STOP_ACTION = 4  # SMAX's no-op: the one action a dead unit has
DEFAULT_MAX_STEPS = 100  # SMAX's default episode limit (SMAC's 3m: 60)
_NO_LIMIT = 2**30


class Frame(NamedTuple):
    """What the agents see in a state: ``obs [n, O]``, ``world_state [S]``, ``action_mask [n, A]`` (int8),
    ``alive [n]`` (allies)."""

    obs: Any
    world_state: Any
    action_mask: Any
    alive: Any


class Outcome(NamedTuple):
    """What a step did: ``rewards [n]``, ``done`` (SMAX's ``__all__``), ``decided`` (a side was wiped out),
    ``won`` (every enemy dead and an ally alive)."""

    rewards: Any
    done: Any
    decided: Any
    won: Any


def seed_to_key(seed: int) -> np.ndarray:
    """``jax.random.PRNGKey(seed)`` for any seed in ``[0, 2**64)``, built in numpy (no x64 flag needed)."""
    seed = int(seed)
    if not 0 <= seed < 2**64:
        raise ValueError(f"seed must be in [0, 2**64), got {seed}")
    return np.array([seed >> 32, seed & 0xFFFFFFFF], dtype=np.uint32)


def _strong(tree: Any) -> Any:
    """Drop JAX weak types: SMAX's reset state holds a weakly typed ``-1``, and the strongly typed state a
    step returns would otherwise make ``jit`` compile the step a second time (2-3 s)."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=x.dtype), tree)


class SMAXKernels:
    """The jitted reset and step of one SMAX configuration (heuristic enemy), shared through :func:`kernels`.

    ``reset(key) -> (key, state, packed)`` and ``step(key, state, actions[n], max_steps) -> (key, state,
    packed)`` split the carried key once per call; ``vector_reset``/``vector_step`` are the same over a
    leading batch axis, the step resetting finished episodes in place (see
    :class:`~sb3_marlsec.envs.smax_vector.SMAXVectorEnv`). ``packed`` is every output in one float32
    vector (exact: the observations are float32, the rest small integers), because fetching each small
    array from JAX costs ~14 us; :meth:`unpack` turns it into numpy :class:`Frame` / :class:`Outcome`.
    """

    def __init__(self, map_name: str, enemy_shoots: bool, attack_mode: str) -> None:
        # SMAX bakes its time limit into the compiled step; it is applied here instead, as an argument, so
        # every limit shares one compilation.
        self.env = HeuristicEnemySMAX(
            scenario=map_name_to_scenario(map_name),
            max_steps=_NO_LIMIT,
            enemy_shoots=enemy_shoots,
            attack_mode=attack_mode,
        )
        inner = self.env._env
        self.agents: tuple[str, ...] = tuple(self.env.agents)
        self.n_agents = len(self.agents)
        self.n_actions = int(inner.num_ally_actions)
        self.obs_dim = int(inner.obs_size)
        self.state_dim = int(inner.state_size)
        self.map_size = (float(inner.map_width), float(inner.map_height))
        self.unit_radii = np.asarray(inner.unit_type_radiuses)
        n, a = self.n_agents, self.n_actions
        frame = [((n, self.obs_dim), np.float32), ((self.state_dim,), np.float32), ((n, a), np.int8)]
        frame.append(((n,), np.bool_))
        outcome = [((n,), np.float32), ((), np.bool_), ((), np.bool_), ((), np.bool_)]
        self._fields = {
            kind: [(math.prod(shape), shape, dtype) for shape, dtype in fields]
            for kind, fields in ((Frame, frame), (Outcome, outcome))
        }
        self.reset = jax.jit(self._packed(self._reset))
        self.step = jax.jit(self._packed(self._step))
        self.vector_reset = jax.jit(jax.vmap(self._packed(self._reset)))
        self.vector_step = jax.jit(jax.vmap(self._packed(self._step_autoreset), in_axes=(0, 0, 0, None)))

    @staticmethod
    def _packed(fn: Any) -> Any:
        def packed(*args: Any) -> tuple[Any, Any, Any]:
            key, state, *parts = fn(*args)
            leaves = [jnp.ravel(x).astype(jnp.float32) for part in parts for x in part]
            return key, state, jnp.concatenate(leaves)

        return packed

    def unpack(self, packed: Any, *kinds: type) -> list[Any]:
        """Split ``packed [..., P]`` into numpy records of ``kinds`` (:class:`Frame`, :class:`Outcome`), in
        the order the kernel packed them; the arrays are fresh and writable."""
        flat = np.array(packed)  # a copy: numpy views of JAX buffers are read-only
        lead, start, records = flat.shape[:-1], 0, []
        for kind in kinds:
            values = []
            for size, shape, dtype in self._fields[kind]:
                part = flat[..., start : start + size].reshape(lead + shape)
                values.append(part if dtype is np.float32 else part.astype(dtype))
                start += size
            records.append(kind(*values))
        if start != flat.shape[-1]:
            raise RuntimeError(f"packed layout mismatch: {start} of {flat.shape[-1]} entries laid out")
        return records

    def _frame(self, obs: dict[str, Any], state: Any) -> Frame:
        masks = self.env.get_avail_actions(state)
        n = self.n_agents
        return Frame(
            obs=jnp.stack([obs[a] for a in self.agents]).astype(jnp.float32),
            world_state=obs["world_state"].astype(jnp.float32),
            action_mask=jnp.stack([masks[a] for a in self.agents]).astype(jnp.int8),
            alive=state.state.unit_alive[:n],
        )

    def _reset(self, key: Any) -> tuple[Any, Any, Frame]:
        key, reset_key = jax.random.split(key)
        obs, state = self.env.reset(reset_key)
        state = _strong(state)
        return key, state, self._frame(obs, state)

    def _step(self, key: Any, state: Any, actions: Any, max_steps: Any) -> tuple[Any, Any, Frame, Outcome]:
        key, step_key = jax.random.split(key)
        joint = {a: actions[i] for i, a in enumerate(self.agents)}
        obs, state, rewards, _, _ = self.env.step_env(step_key, state, joint)
        alive = state.state.unit_alive
        allies_alive, enemies_alive = jnp.any(alive[: self.n_agents]), jnp.any(alive[self.n_agents :])
        decided = ~allies_alive | ~enemies_alive
        # SMAX's is_terminal, with the limit on the incremented counter (SMAX reads the old one: off by one).
        done = decided | (state.state.step >= max_steps)
        state = _strong(state.replace(state=state.state.replace(done=done)))
        outcome = Outcome(
            rewards=jnp.stack([rewards[a] for a in self.agents]).astype(jnp.float32),
            done=done,
            decided=decided,
            won=~enemies_alive & allies_alive,
        )
        return key, state, self._frame(obs, state), outcome

    def _step_autoreset(
        self, key: Any, state: Any, actions: Any, max_steps: Any
    ) -> tuple[Any, Any, Frame, Outcome, Frame]:
        key, state, final, outcome = self._step(key, state, actions, max_steps)
        # Both branches are computed and one is selected (vmap); a continuing episode keeps the exact key
        # stream of the single env, a finished one starts a new episode from its carried key.
        new_key, new_state, first = self._reset(key)

        def pick(fresh: Any, old: Any) -> Any:
            return jax.lax.select(outcome.done, fresh, old)

        return (
            pick(new_key, key),
            jax.tree.map(pick, new_state, state),
            jax.tree.map(pick, first, final),
            outcome,
            final,
        )


def kernels(map_name: str = "3m", enemy_shoots: bool = True, attack_mode: str = "closest") -> SMAXKernels:
    """The (cached) :class:`SMAXKernels` of one configuration: jit compiles once per process."""
    return _cached_kernels(str(map_name), bool(enemy_shoots), str(attack_mode))


@functools.cache
def _cached_kernels(map_name: str, enemy_shoots: bool, attack_mode: str) -> SMAXKernels:
    return SMAXKernels(map_name, enemy_shoots, attack_mode)


def check_options(max_steps: int, attack_mode: str, invalid_action: str) -> None:
    """Raise ``ValueError`` for an option SMAX would silently misread."""
    if not 1 <= int(max_steps) < _NO_LIMIT:
        raise ValueError(f"max_steps must be in [1, {_NO_LIMIT}), got {max_steps}")
    if attack_mode not in ("closest", "random"):
        raise ValueError(f"attack_mode must be 'closest' or 'random', got {attack_mode!r}")
    if invalid_action not in INVALID_ACTION_MODES:
        valid = list(INVALID_ACTION_MODES)
        raise ValueError(f"invalid_action must be one of {valid}, got {invalid_action!r}")


def invalid_action_message(where: str, action: int, mask: np.ndarray) -> str:
    valid = np.flatnonzero(mask).tolist()
    return (
        f"{where} played action {action}, which its action mask forbids; valid actions: {valid} "
        "(0-3 move, 4 stop, 5+ shoot enemy; see infos['action_mask']). invalid_action='ignore' lets SMAX "
        "play forbidden actions as a stop"
    )


class SMAXParallelEnv(ParallelEnv):
    """SMAX ``3m`` with the heuristic enemy as a PettingZoo ``ParallelEnv`` (see the module docstring).

    Observations are float32 numpy arrays in ``Box(-1, 1, (75,))``; ``state()`` is SMAX's world state
    (float32, 72 values: per unit health, position, weapon cooldown, type bits; then teams and types).
    ``infos[agent]["action_mask"]`` (int8, 1 = available) comes with every reset and step, and the last
    step of an episode adds ``infos[agent]["battle_won"]`` (bool) for the agents that took it. A unit that
    dies leaves ``agents`` with ``terminations`` True; when one side is wiped out every remaining agent
    terminates, at the time limit every remaining agent is truncated. Actions given for agents that have
    already left are ignored.

    Seeding: ``reset(seed=s)`` starts the episode from ``PRNGKey(s)`` (split once per step) and reseeds the
    numpy stream from which a later ``reset()`` draws its episode key; the same seed and actions give the
    same episode.

    :param seed: seeds the numpy stream of episode keys (``make_env`` also resets once with it).
    :param render_mode: ``"rgb_array"`` (a matplotlib picture of the units) or None.
    :param max_steps: episode length limit in env steps (SMAX's default 100; SMAC's ``3m`` uses 60).
    :param enemy_shoots: whether the heuristic enemy fires.
    :param attack_mode: the heuristic enemy's targeting, ``"closest"`` or ``"random"``.
    :param invalid_action: ``"raise"`` (default; like SMAC, which asserts on unavailable actions) raises a
        ``ValueError`` naming the agent, the action and the valid ones; ``"ignore"`` skips the check (a bit
        faster) and passes the action to SMAX, where a forbidden shot is a stop whose target the teammates
        still see as the unit's last action.
    """

    metadata = {"render_modes": ["rgb_array"], "name": "smax_3m", "is_parallelizable": True, "render_fps": 2}

    def __init__(
        self,
        *,
        seed: int | None = None,
        render_mode: str | None = None,
        max_steps: int = DEFAULT_MAX_STEPS,
        enemy_shoots: bool = True,
        attack_mode: str = "closest",
        invalid_action: str = "raise",
    ) -> None:
        check_options(max_steps, attack_mode, invalid_action)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self._k = kernels("3m", enemy_shoots, attack_mode)
        self.render_mode = render_mode
        self.invalid_action = invalid_action
        self.max_steps = int(max_steps)
        self._max_steps = np.int32(self.max_steps)
        self.possible_agents = list(self._k.agents)
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        obs_space = spaces.Box(-1.0, 1.0, shape=(self._k.obs_dim,), dtype=np.float32)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: spaces.Discrete(self._k.n_actions) for a in self.possible_agents}
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(self._k.state_dim,), dtype=np.float32)
        self._np_rng = np.random.default_rng(seed)
        self._key: Any = None
        self._state: Any = None
        self._frame: Frame | None = None
        self._figure: Any = None

    def observation_space(self, agent: str) -> spaces.Space:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        if seed is not None:
            self._np_rng = np.random.default_rng(seed)
            key = seed_to_key(seed)
        else:
            key = seed_to_key(int(self._np_rng.integers(2**63)))
        self._key, self._state, packed = self._k.reset(key)
        (self._frame,) = self._k.unpack(packed, Frame)
        self.agents = list(self.possible_agents)
        obs, mask = self._frame.obs, self._frame.action_mask
        return (
            {a: obs[i] for i, a in enumerate(self.agents)},
            {a: {"action_mask": mask[i]} for i, a in enumerate(self.agents)},
        )

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("the episode is over (or never began): call reset() first")
        joint = self._joint_action(actions)
        self._key, self._state, packed = self._k.step(self._key, self._state, joint, self._max_steps)
        frame, (rewards, done, decided, won) = self._k.unpack(packed, Frame, Outcome)
        self._frame = frame
        acted = [(a, self._index[a]) for a in self.agents]
        truncated = bool(done) and not bool(decided)
        obs = {a: frame.obs[i] for a, i in acted}
        rew = {a: float(rewards[i]) for a, i in acted}
        terms = {a: bool(done and decided) or not frame.alive[i] for a, i in acted}
        truncs = {a: truncated and not terms[a] for a, _ in acted}
        infos: dict[str, dict[str, Any]] = {a: {"action_mask": frame.action_mask[i]} for a, i in acted}
        if done:
            for info in infos.values():
                info["battle_won"] = bool(won)
            self.agents = []
        else:
            self.agents = [a for a, i in acted if frame.alive[i]]
        return obs, rew, terms, truncs, infos

    def _joint_action(self, actions: dict[str, Any]) -> np.ndarray:
        unknown = [a for a in actions if a not in self._index]
        missing = [a for a in self.agents if a not in actions]
        if unknown or missing:
            raise ValueError(
                f"actions must cover the live agents {self.agents}: unknown {unknown}, missing {missing}"
            )
        joint = np.full(len(self.possible_agents), STOP_ACTION, dtype=np.int32)
        n_actions = self._k.n_actions
        mask = self._frame.action_mask
        for agent in self.agents:
            i = self._index[agent]
            value = np.asarray(actions[agent])
            if value.size != 1 or value.dtype.kind not in "iub":
                raise ValueError(f"action of {agent!r} must be one integer, got {actions[agent]!r}")
            action = int(value.reshape(()))
            if not 0 <= action < n_actions:
                raise ValueError(f"action of {agent!r} is {action}, outside Discrete({n_actions})")
            if self.invalid_action == "raise" and not mask[i, action]:
                raise ValueError(invalid_action_message(f"agent {agent!r}", action, mask[i]))
            joint[i] = action
        return joint

    def snapshot_state(self) -> tuple[Any, ...]:
        """Everything a step reads or writes (the white-box counterfactual branches from it): the JAX
        state and key (immutable, so kept by reference), the last frame, the live agents, the key stream."""
        return (self._key, self._state, self._frame, list(self.agents), self._np_rng.bit_generator.state)

    def restore_state(self, snap: tuple[Any, ...]) -> None:
        """Put the env back into the state :meth:`snapshot_state` recorded."""
        self._key, self._state, self._frame, agents, rng = snap
        self.agents = list(agents)
        self._np_rng.bit_generator.state = rng

    def state(self) -> np.ndarray:
        """SMAX's world state (float32 ``[72]``), for centralised critics and mixers such as QMIX."""
        if self._frame is None:
            raise RuntimeError("call reset() before state()")
        return self._frame.world_state.copy()

    def render(self) -> np.ndarray | None:
        """An ``[H, W, 3]`` uint8 picture of the live units (allies blue, enemies red), or None (with a
        warning, as PettingZoo's MPE does) when ``render_mode`` is None."""
        if self.render_mode is None:
            from gymnasium import logger

            logger.warn("You are calling render method without specifying any render mode.")
            return None
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        inner = jax.device_get(self._state.state)
        return render_units(
            np.asarray(inner.unit_positions),
            np.asarray(inner.unit_alive),
            self._k.unit_radii[np.asarray(inner.unit_types)],
            n_allies=len(self.possible_agents),
            map_size=self._k.map_size,
            title=f"smax_3m  step {int(inner.step)}",
            figure=self._get_figure(),
        )

    def _get_figure(self) -> Any:
        if self._figure is None:
            from matplotlib.figure import Figure

            self._figure = Figure(figsize=(4, 4), dpi=80)
        return self._figure

    def close(self) -> None:
        self._figure = None


def render_units(
    positions: np.ndarray,
    alive: np.ndarray,
    radii: np.ndarray,
    *,
    n_allies: int,
    map_size: tuple[float, float],
    title: str = "",
    figure: Any = None,
) -> np.ndarray:
    """Draw live units as circles on the map (allies blue, enemies red); returns ``[H, W, 3]`` uint8."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    fig = figure if figure is not None else Figure(figsize=(4, 4), dpi=80)
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    fig.clear()
    ax = fig.add_axes((0.02, 0.02, 0.96, 0.9))
    ax.set_xlim(0, map_size[0])
    ax.set_ylim(0, map_size[1])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=9)
    for i in np.flatnonzero(alive):
        color = "tab:blue" if i < n_allies else "tab:red"
        ax.add_patch(Circle(tuple(positions[i]), float(radii[i]), color=color))
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def make_smax(name: str = "smax_3m", **kwargs: Any) -> SMAXParallelEnv:
    """Build SMAX env ``name`` (:data:`SMAX_MAPS`); with ``seed``, it is reset once with it (as MPE envs are).

    :raises ValueError: for an unknown keyword, listing the valid ones.
    """
    if name not in SMAX_MAPS:
        raise ValueError(f"unknown SMAX environment {name!r}; valid: {list(SMAX_MAPS)}")
    unknown = sorted(set(kwargs) - set(SMAX_KWARGS))
    if unknown:
        raise ValueError(f"unknown keyword argument(s) {unknown} for {name!r}; valid: {sorted(SMAX_KWARGS)}")
    env = SMAXParallelEnv(**kwargs)
    if kwargs.get("seed") is not None:
        env.reset(seed=kwargs["seed"])
    return env
