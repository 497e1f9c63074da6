"""A trained MADDPG team (Lowe et al. 2017) as a frozen ``Team``: decentralised actors ``mu_i(o_i)``.

``act`` plays the softmax of each actor's logits (the mode of its Gumbel-softmax policy, read by MPE as
the continuous movement action); ``action_probs`` is that same softmax (as the design defines ``pi_j``
for MADDPG: the softmax of the actor's logits, not a Gumbel sample).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th

from sb3_marlsec.nn.batched import BatchedMLP
from sb3_marlsec.nn.layout import AgentLayout, gumbel_softmax, segmented_softmax
from sb3_marlsec.teams.base import Team, overwritten_init
from sb3_marlsec.type_aliases import ActionDict, MaskDict, ObsDict, ProbsDict


class MADDPGTeam(Team):
    """The actors of a MADDPG run, frozen (a copy with gradients off).

    :param actor: the batched actor network (copied).
    :param layout: agents' observation and action sizes.
    :param action_spaces: each agent's action space.
    :param observation_spaces: each agent's observation space.
    :param hidden: the actor's hidden sizes (for saving).
    """

    kind = "maddpg"

    def __init__(
        self, actor: BatchedMLP, layout: AgentLayout, *, action_spaces, observation_spaces, hidden
    ) -> None:
        super().__init__(action_spaces=action_spaces, observation_spaces=observation_spaces)
        if list(layout.agents) != self.agents:
            raise ValueError(f"layout agents {list(layout.agents)} differ from the spaces' {self.agents}")
        self.layout = layout
        self.hidden = tuple(int(h) for h in hidden)
        with overwritten_init():
            self.actor = BatchedMLP(layout.n_agents, layout.max_obs, self.hidden, layout.max_act)
        self.actor.load_state_dict(actor.state_dict())
        self.actor.requires_grad_(False)
        self.actor.eval()
        self._masks = layout.segment_masks()
        self._obs_buf = np.zeros((layout.n_agents, layout.max_obs), dtype=np.float32)
        self._generator = th.Generator().manual_seed(0)

    def _logits(self, obs: ObsDict) -> th.Tensor:
        self._obs_buf[:] = 0.0
        self.layout.pad_obs(obs, self._obs_buf)
        with th.no_grad():
            return self.actor(th.from_numpy(self._obs_buf).unsqueeze(1))  # [A, 1, max_act]

    def _out(self, probs: th.Tensor, obs: ObsDict) -> dict[str, np.ndarray]:
        rows = probs[:, 0, :].numpy()
        return {
            agent: rows[a, :dim].copy()
            for a, (agent, dim) in enumerate(zip(self.layout.agents, self.layout.act_dims, strict=True))
            if agent in obs
        }

    def act(
        self, obs: ObsDict, deterministic: bool = True, action_masks: MaskDict | None = None
    ) -> ActionDict:
        """Softmax of the logits (deterministic) or a Gumbel-softmax sample, as float32 MPE actions."""
        logits = self._logits(obs)
        if deterministic:
            probs = segmented_softmax(logits, self._masks)
        else:
            probs = gumbel_softmax(logits, self._masks, self._generator)
        return self._out(probs, obs)

    def action_probs(self, obs: ObsDict, action_masks: MaskDict | None = None) -> ProbsDict:
        """Softmax of the actor's logits (segments of speaking agents each sum to 1; renormalised)."""
        probs = self._out(segmented_softmax(self._logits(obs), self._masks), obs)
        return {agent: p.astype(np.float64) / p.sum() for agent, p in probs.items()}

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self._generator.manual_seed(seed)

    def parameters(self) -> dict[str, np.ndarray]:
        return {k: v.detach().numpy().copy() for k, v in self.actor.state_dict().items()}

    def _config(self) -> dict[str, Any]:
        return {"layout": self.layout.to_json(), "hidden": list(self.hidden)}

    @classmethod
    def _from_saved(cls, config, arrays, *, action_spaces, observation_spaces) -> MADDPGTeam:
        layout = AgentLayout.from_json(config["layout"])
        actor = BatchedMLP(layout.n_agents, layout.max_obs, config["hidden"], layout.max_act)
        actor.load_state_dict({k: th.from_numpy(v) for k, v in arrays.items()})
        return cls(
            actor,
            layout,
            action_spaces=action_spaces,
            observation_spaces=observation_spaces,
            hidden=config["hidden"],
        )
