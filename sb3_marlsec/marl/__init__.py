"""Victim trainers, batched over agents: ``MADDPG`` (MPE) and ``QMIX`` (SMAX; needs the ``smax`` extra)."""

from __future__ import annotations

from typing import Any

__all__ = ["MADDPG", "QMIX", "MADDPGConfig", "QMIXConfig"]


def __getattr__(name: str) -> Any:  # lazy: teams import marl.batched, MADDPG imports teams, QMIX imports JAX
    if name in ("MADDPG", "MADDPGConfig"):
        from sb3_marlsec.marl import maddpg

        return getattr(maddpg, name)
    if name in ("QMIX", "QMIXConfig"):
        from sb3_marlsec.marl import qmix

        return getattr(qmix, name)
    raise AttributeError(name)
