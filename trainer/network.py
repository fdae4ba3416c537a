"""The Q-network the trainer learns and exports, and its greedy masked policy.

``QNetwork`` maps an observation to the Q value of each of the 8 headings; ``VehicleQ`` puts one
shared network, or one per vehicle (the paper's Algorithm 1), behind one call. A masked heading
is never chosen (:func:`masked_argmax`), neither by the policy nor in the Double-DQN target.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


class QNetwork(nn.Module):
    """Observation -> Q value of each of the 8 headings: two hidden ReLU layers."""

    def __init__(self, obs_dim: int, hidden: int = 256, n_actions: int = 8) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(obs_dim, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, n_actions),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class VehicleQ(nn.Module):
    """One QNetwork shared by all vehicles, or one per vehicle, behind one call."""

    def __init__(self, obs_dim: int, hidden: int, n_nets: int) -> None:
        super().__init__()
        self.nets = nn.ModuleList(QNetwork(obs_dim, hidden) for _ in range(n_nets))

    def forward(self, x: torch.Tensor, vehicle: torch.Tensor | None = None) -> torch.Tensor:
        if len(self.nets) == 1:
            return self.nets[0](x)
        out = torch.empty(x.shape[0], 8, dtype=x.dtype)
        for i, net in enumerate(self.nets):
            sel = vehicle == i
            if sel.any():
                out[sel] = net(x[sel])
        return out


def masked_argmax(q: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The best allowed action of each row: a masked heading is never chosen."""
    return q.masked_fill(~mask, -torch.inf).argmax(dim=1)


class QPolicy:
    """A torch Q-network as a policy (greedy, masked), for evaluations during training."""

    name = "ddqn-torch"

    def __init__(self, q: VehicleQ) -> None:
        self.q = q

    def act(self, s) -> np.ndarray:
        with torch.no_grad():
            qv = self.q(torch.from_numpy(s.policy_input()), torch.from_numpy(s.vehicle))
        return masked_argmax(qv, torch.from_numpy(s.mask)).numpy()
