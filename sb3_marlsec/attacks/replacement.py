"""The *what* half of the non-learned attacks: the action that replaces the compromised agent's own.

The paper's randomly- and strategically-timed attacks replace ``m``'s action by its least-likely action
under its own policy, ``argmin_a pi_m(a|s)`` (as in the paper's reference code, and as the design defines
them); the option ``uniform`` draws a uniformly random action instead.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from sb3_marlsec.type_aliases import Action

REPLACEMENTS = ("least_likely", "uniform")


def least_likely(probs: np.ndarray, space: spaces.Space, mask: np.ndarray | None = None) -> Action:
    """``argmin_a pi(a|s)`` among allowed actions, as an action of ``space``.

    ``Discrete``: the index. ``Box`` (MPE's continuous movement vector): the one-hot vector of that
    choice, i.e. the discrete action MPE reads as moving that way at full strength.
    """
    p = np.asarray(probs, dtype=np.float64).copy()
    if mask is not None:
        p[~np.asarray(mask, dtype=bool)] = np.inf
    choice = int(np.argmin(p))
    if isinstance(space, spaces.Discrete):
        return int(space.start + choice)
    if isinstance(space, spaces.Box):
        action = np.zeros(space.shape, dtype=space.dtype)
        action.reshape(-1)[choice] = 1.0
        return np.clip(action, space.low, space.high)
    raise TypeError(f"no least-likely action in space {space!r}; supported: Box, Discrete")


def uniform(space: spaces.Space, rng: np.random.Generator, mask: np.ndarray | None = None) -> Action:
    """A uniformly random action of ``space`` (among the available ones under ``mask``, ``Discrete``)."""
    if isinstance(space, spaces.Discrete):
        if mask is not None:
            return int(space.start + rng.choice(np.flatnonzero(np.asarray(mask))))
        return int(space.start + rng.integers(space.n))
    if isinstance(space, spaces.Box):
        return rng.uniform(space.low, space.high).astype(space.dtype)
    raise TypeError(f"no uniform action in space {space!r}; supported: Box, Discrete")
