"""The QMIX agent network (Rashid et al. 2018): one recurrent network shared by every agent.

Its input is ``[observation, last action (one-hot), agent id (one-hot)]`` (:func:`agent_inputs`), as in
PyMARL's ``RNNAgent``; the trainer (:mod:`sb3_marlsec.marl.qmix`) and the frozen team
(:mod:`sb3_marlsec.teams.qmix`) both build it from here.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from torch import nn
from torch.nn import functional


class RNNAgent(nn.Module):
    """The shared agent network: ``[obs, last action, agent id] -> fc -> GRU -> Q`` over the actions.

    :meth:`forward` takes one step (acting); :meth:`unroll` a whole sequence in one fused ``nn.GRU`` call
    (training: ~5x faster on this CPU than a Python loop of single steps, same function).
    """

    def __init__(self, input_dim: int, hidden: int, n_actions: int) -> None:
        super().__init__()
        self.hidden = hidden
        self.fc1 = nn.Linear(input_dim, hidden)
        self.rnn = nn.GRU(hidden, hidden, batch_first=True)
        self.fc2 = nn.Linear(hidden, n_actions)

    def forward(self, inputs: th.Tensor, h: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``inputs [N, D], h [N, H] -> Q [N, A], h' [N, H]``."""
        out, h_next = self.rnn(functional.relu(self.fc1(inputs)).unsqueeze(1), h.unsqueeze(0))
        return self.fc2(out[:, 0]), h_next[0]

    def _load_from_state_dict(self, state_dict: dict, prefix: str, *args: Any, **kwargs: Any) -> None:
        # weights saved by the earlier GRUCell version of this network: same tensors, other names
        for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
            old = f"{prefix}rnn.{name}"
            if old in state_dict:
                state_dict[f"{old}_l0"] = state_dict.pop(old)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def unroll(self, inputs: th.Tensor) -> th.Tensor:
        """``inputs [N, T, D] -> Q [N, T, A]`` from a zero state (every sequence is one episode)."""
        out, _ = self.rnn(functional.relu(self.fc1(inputs)))
        return self.fc2(out)


def agent_inputs(obs: np.ndarray | th.Tensor, last_actions: th.Tensor, n_actions: int) -> th.Tensor:
    """``obs [..., n, d]`` and ``last_actions [..., n]`` (-1: none yet) -> ``[..., n, d + A + n]``."""
    obs = th.as_tensor(obs, dtype=th.float32)
    n = obs.shape[-2]
    onehot = functional.one_hot(last_actions.clamp(min=0).long(), n_actions).float()
    onehot = onehot * (last_actions >= 0).unsqueeze(-1).float()
    ids = th.eye(n).expand(*obs.shape[:-2], n, n)
    return th.cat([obs, onehot, ids], dim=-1)
