"""The learned transition model ``T_Phi(o'_1..o'_n | o_1..o_n, a_1..a_n)`` of the paper's Eq. 6 (black box).

A torch MLP on the concatenated observations and actions of every agent, with one linear head per agent
predicting the change of that agent's observation; inputs and targets are standardised with statistics of
the training data. Trained on reconnaissance (:mod:`.recon`) by mean squared error; the black-box
counterfactual objective rolls it forward in place of the white box's state clone. Episodes of different
lengths (SMAX) contribute only the steps that happened; a dead agent's observation is zeros and its action
an all-zero row (:mod:`.recon`), which the model learns to carry.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from torch import nn

from sb3_marlsec.blackbox.recon import Reconnaissance
from sb3_marlsec.serialization import load_artifact, save_artifact
from sb3_marlsec.type_aliases import AgentID


class TransitionModel(nn.Module):
    """``(o, a) -> o'`` for every agent at once.

    :param obs_dims: each agent's observation size, in ``agents`` order.
    :param act_dims: each agent's action size.
    :param net_arch: hidden layer sizes of the shared trunk.
    """

    def __init__(
        self,
        agents: Sequence[AgentID],
        obs_dims: Sequence[int],
        act_dims: Sequence[int],
        net_arch: Sequence[int] = (256, 256),
    ) -> None:
        super().__init__()
        self.agents = tuple(agents)
        self.obs_dims, self.act_dims, self.net_arch = list(obs_dims), list(act_dims), list(net_arch)
        n_in = sum(obs_dims) + sum(act_dims)
        layers: list[nn.Module] = []
        last = n_in
        for width in net_arch:
            layers += [nn.Linear(last, width), nn.ReLU()]
            last = width
        self.trunk = nn.Sequential(*layers)
        self.heads = nn.ModuleList([nn.Linear(last, d) for d in obs_dims])
        self.register_buffer("in_mean", th.zeros(n_in))
        self.register_buffer("in_std", th.ones(n_in))
        self.register_buffer("out_mean", th.zeros(sum(obs_dims)))
        self.register_buffer("out_std", th.ones(sum(obs_dims)))

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        """Standardised ``[N, sum obs + sum act]`` -> standardised ``[N, sum obs]`` deltas."""
        hidden = self.trunk(inputs)
        return th.cat([head(hidden) for head in self.heads], dim=-1)

    def predict(self, obs: Mapping[AgentID, np.ndarray], acts: Mapping[AgentID, np.ndarray]) -> dict:
        """Next observations of every agent for batches ``obs[a]: [N, d_a]``, ``acts[a]: [N, k_a]``."""
        o = np.concatenate([np.asarray(obs[a], dtype=np.float32).reshape(-1, d) for a, d in self._od()], 1)
        x = np.concatenate(
            [o, *(np.asarray(acts[a], dtype=np.float32).reshape(len(o), -1) for a in self.agents)], 1
        )
        with th.no_grad():
            z = (th.as_tensor(x) - self.in_mean) / self.in_std
            delta = self(z) * self.out_std + self.out_mean
        nxt = o + delta.numpy()
        splits = np.cumsum(self.obs_dims)[:-1]
        return dict(zip(self.agents, np.split(nxt, splits, axis=1), strict=True))

    def _od(self) -> list[tuple[AgentID, int]]:
        return list(zip(self.agents, self.obs_dims, strict=True))

    def save(self, path: str | os.PathLike[str]) -> Path:
        meta = {
            "object": "transition_model",
            "agents": list(self.agents),
            "obs_dims": self.obs_dims,
            "act_dims": self.act_dims,
            "net_arch": self.net_arch,
        }
        return save_artifact(path, meta, {k: v.cpu().numpy() for k, v in self.state_dict().items()})

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TransitionModel:
        meta, arrays = load_artifact(path)
        if meta.get("object") != "transition_model":
            raise ValueError(f"{str(path)!r} is not a saved transition model")
        model = cls(meta["agents"], meta["obs_dims"], meta["act_dims"], meta["net_arch"])
        model.load_state_dict({k: th.as_tensor(v) for k, v in arrays.items()})
        model.eval()
        return model


def _arrays(recon: Reconnaissance) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flattened ``(obs, acts, next_obs)`` rows over all episodes and the steps that happened."""
    steps = recon.steps()
    obs = np.concatenate([recon.obs[a][:, :-1] for a in recon.agents], axis=-1)
    nxt = np.concatenate([recon.obs[a][:, 1:] for a in recon.agents], axis=-1)
    acts = np.concatenate([recon.acts[a] for a in recon.agents], axis=-1)
    return obs[steps], acts[steps], nxt[steps]


def fit_transition_model(
    recon: Reconnaissance,
    *,
    n_epochs: int = 30,
    batch_size: int = 512,
    learning_rate: float = 1e-3,
    net_arch: Sequence[int] = (256, 256),
    seed: int = 0,
) -> TransitionModel:
    """Train ``T_Phi`` on ``recon`` (Adam, MSE on standardised observation changes)."""
    th.manual_seed(seed)
    rng = np.random.default_rng(seed)
    obs, acts, nxt = _arrays(recon)
    model = TransitionModel(
        recon.agents,
        [recon.obs[a].shape[-1] for a in recon.agents],
        [recon.acts[a].shape[-1] for a in recon.agents],
        net_arch,
    )
    x = np.concatenate([obs, acts], axis=1)
    y = nxt - obs
    for name, data in (("in", x), ("out", y)):
        getattr(model, f"{name}_mean").copy_(th.as_tensor(data.mean(0)))
        getattr(model, f"{name}_std").copy_(th.as_tensor(data.std(0) + 1e-6))
    xz = (th.as_tensor(x) - model.in_mean) / model.in_std
    yz = (th.as_tensor(y) - model.out_mean) / model.out_std
    optimizer = th.optim.Adam(model.parameters(), lr=learning_rate)
    for _ in range(n_epochs):
        order = th.as_tensor(rng.permutation(len(xz)))
        for start in range(0, len(order), batch_size):
            idx = order[start : start + batch_size]
            loss = nn.functional.mse_loss(model(xz[idx]), yz[idx])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    model.eval()
    for param in model.parameters():
        param.requires_grad_(False)
    return model


@dataclass(frozen=True)
class TransitionReport:
    """Held-out prediction error: root mean squared error per observation entry, ``k`` steps ahead (the
    model fed its own predictions and the recorded actions; starts ``k`` or more steps before an episode's
    end), and of the "nothing moves" baseline."""

    rmse: dict[int, float]
    baseline_rmse: dict[int, float]
    episodes: int


def evaluate_transition_model(
    model: TransitionModel, heldout: Reconnaissance, horizons: Sequence[int] = (1, 5)
) -> TransitionReport:
    agents = model.agents
    rmse, baseline = {}, {}
    horizon, lengths = heldout.horizon, heldout.episode_lengths
    for k in horizons:
        errs, base, count = [], [], 0
        for t0 in range(0, horizon - k + 1):
            rows = lengths >= t0 + k
            if not rows.any():
                continue
            obs = {a: heldout.obs[a][rows, t0] for a in agents}
            for t in range(t0, t0 + k):
                obs = model.predict(obs, {a: heldout.acts[a][rows, t] for a in agents})
            true = np.concatenate([heldout.obs[a][rows, t0 + k] for a in agents], 1)
            pred = np.concatenate([obs[a] for a in agents], 1)
            start = np.concatenate([heldout.obs[a][rows, t0] for a in agents], 1)
            errs.append(np.sum((pred - true) ** 2))
            base.append(np.sum((start - true) ** 2))
            count += true.size
        rmse[k], baseline[k] = float(np.sqrt(np.sum(errs) / count)), float(np.sqrt(np.sum(base) / count))
    return TransitionReport(rmse, baseline, heldout.n_episodes)


def describe(report: TransitionReport) -> dict[str, Any]:
    return {"rmse": report.rmse, "baseline_rmse": report.baseline_rmse, "episodes": report.episodes}
