"""Victim trainers, batched over agents: ``MADDPG`` (QMIX arrives with the SMAX work)."""

from __future__ import annotations

from typing import Any

__all__ = ["MADDPG", "MADDPGConfig"]


def __getattr__(name: str) -> Any:  # lazy: teams import marl.batched, and MADDPG imports teams
    if name in __all__:
        from sb3_marlsec.marl import maddpg

        return getattr(maddpg, name)
    raise AttributeError(name)
