"""`social-lstm`: Social-LSTM (Alahi et al., CVPR 2016).

Every pedestrian has an LSTM; at each step the hidden states of the neighbours are summed into an occupancy grid
of GRID x GRID cells of CELL metres centred on the pedestrian ("social pooling"), embedded, and fed to the LSTM
beside the embedding of the pedestrian's own displacement (displacements, not absolute positions, so that the
model does not depend on where the scene is). The output is a bivariate Gaussian of the next displacement. The
12 future steps are sampled step by step: in sample s every pedestrian draws its next displacement from its own
noise, and the next step's pooling sees the neighbours' positions and hidden states of that same sample, so the
S samples are joint rollouts of the scene.

One change for speed: the neighbours' hidden states are projected to POOL_DIM channels before they are summed into
the grid (the grid embedding is linear in them anyway, so this is a low-rank form of the published embedding); it
cuts the pooling cost, which grows with pedestrians squared, by hidden / POOL_DIM.
"""
from __future__ import annotations

import torch
from torch import nn

from ..contract import PRED_LEN, ContractModel, tie
from ..geometry import Gaussian2d, displacements, masked_nll
from ..interactions import mlp

GRID = 4
CELL = 2.0  # metres: the neighbourhood is an 8 m x 8 m square
POOL_DIM = 8


class SocialLSTM(ContractModel):
    uses_social = True

    def __init__(self, name: str = "social-lstm", description: str = "", embed: int = 16, hidden: int = 32):
        super().__init__()
        self.name = name
        self.description = description or ("Social-LSTM: occupancy-grid social pooling of neighbours' hidden "
                                           "states, bivariate Gaussian sampled step by step.")
        self.embed_dim, self.hidden = embed, hidden
        self.embed = mlp([2, embed], final_activation=True)
        self.pool_project = nn.Linear(hidden, POOL_DIM, bias=False)
        self.pool_embed = mlp([GRID * GRID * POOL_DIM, embed], final_activation=True)
        self.cell = nn.LSTMCell(2 * embed, hidden)
        self.out = nn.Linear(hidden, 5)

    def config(self) -> dict:
        return dict(name=self.name, description=self.description, embed=self.embed_dim, hidden=self.hidden)

    def _step(self, pos, disp, mask, h, c):
        """One LSTM step for every pedestrian of R scenes: pos, disp [R,N,2], mask [R,N], h, c [R,N,H]."""
        r, n, _ = pos.shape
        rel = pos[:, None] - pos[:, :, None]  # [R,N,N,2], entry i,k = X^k - X^i
        cell_xy = torch.floor(rel / CELL + GRID / 2)
        inside = ((cell_xy >= 0) & (cell_xy < GRID)).all(-1)
        others = mask[:, None, :] * (1 - torch.eye(n, dtype=pos.dtype, device=pos.device))
        index = (cell_xy[..., 0] * GRID + cell_xy[..., 1]).clamp(0, GRID * GRID - 1)
        cells = torch.arange(GRID * GRID, dtype=pos.dtype, device=pos.device)
        onehot = (index[..., None] == cells).to(pos.dtype) * (inside.to(pos.dtype) * others)[..., None]
        social = torch.einsum("rikg,rkp->rigp", onehot, self.pool_project(h)).reshape(r, n, GRID * GRID * POOL_DIM)
        x = torch.cat([self.embed(disp), self.pool_embed(social)], -1).reshape(r * n, -1)
        h2, c2 = self.cell(x, (h.reshape(r * n, -1), c.reshape(r * n, -1)))
        return h2.reshape(r, n, -1), c2.reshape(r, n, -1)

    def _encode(self, ped_obs, ped_mask):
        b, n = ped_mask.shape
        disp, _ = displacements(ped_obs)
        h = torch.zeros(b, n, self.hidden, dtype=ped_obs.dtype, device=ped_obs.device)
        c = torch.zeros_like(h)
        for t in range(ped_obs.shape[2]):
            h, c = self._step(ped_obs[:, :, t], disp[:, :, t], ped_mask, h, c)
        return h, c

    def forward(self, ped_obs, ped_mask, veh_obs, veh_mask, noise):
        b, s, n, _ = noise.shape
        h, c = self._encode(ped_obs, ped_mask)
        rows = lambda x: x[:, None].expand(b, s, *x.shape[1:]).reshape(b * s, *x.shape[1:])  # noqa: E731
        h, c, mask, pos = rows(h), rows(c), rows(ped_mask), rows(ped_obs[:, :, -1])
        z = noise.reshape(b * s, n, PRED_LEN, 2)
        out = []
        for t in range(PRED_LEN):
            g = Gaussian2d(self.out(h))  # [R,N,5]: the distribution of the next displacement
            disp = g.sample(z[:, None, :, t])[:, 0]  # [R,N,2]
            pos = pos + disp
            out.append(pos)
            if t + 1 < PRED_LEN:
                h, c = self._step(pos, disp, mask, h, c)
        pred = torch.stack(out, 2).reshape(b, s, n, PRED_LEN, 2)
        return pred + tie(veh_obs) + tie(veh_mask)

    def loss(self, ped_obs, ped_mask, veh_obs, veh_mask, ped_fut):
        h, c = self._encode(ped_obs, ped_mask)
        positions = torch.cat([ped_obs[:, :, -1:], ped_fut], 2)
        target = positions.diff(dim=2)  # [B,N,12,2]
        outs = []
        for t in range(PRED_LEN):
            outs.append(self.out(h))
            if t + 1 < PRED_LEN:  # teacher forcing: the true next position and displacement
                h, c = self._step(positions[:, :, t + 1], target[:, :, t], ped_mask, h, c)
        g = Gaussian2d(torch.stack(outs, 2))
        return masked_nll(g, target, ped_mask)
