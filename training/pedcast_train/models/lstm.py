"""The LSTM encoder-decoder family: `lstm`, `si-lstm`, `si-pvi-lstm` and the velocity variants.

An LSTM encodes each pedestrian's 8 observed displacements; the SI and PVI features (interactions.py) are computed
once, at the last observed step, and concatenated to the encoding; the concatenation initialises an LSTM decoder
that predicts a bivariate Gaussian of the next displacement and is fed back a sample of it, for 12 steps, unrolled
in the graph. Each of the S samples is its own autoregressive rollout driven by its own noise (K = 24: one
standard normal pair per step), so samples are real samples of the model, not copies. Training is teacher-forced
with the Gaussian negative log-likelihood.
"""
from __future__ import annotations

import torch
from torch import nn

from ..contract import PRED_LEN, ContractModel, tie
from ..geometry import Gaussian2d, displacements, future_displacements, masked_nll
from ..interactions import PVIExtractor, SocialMaxPool, mlp

LSTM_MODELS: dict[str, dict] = {
    "lstm": dict(social=False, pvi=False, description="LSTM encoder-decoder per pedestrian, no interactions."),
    "si-lstm": dict(social=True, pvi=False,
                    description="LSTM encoder-decoder with the social interaction (SI) extractor."),
    "si-pvi-lstm": dict(social=True, pvi=True,
                        description="LSTM encoder-decoder with SI and the pedestrian-vehicle interaction (PVI) "
                                    "extractor (the paper's proposed sequential model)."),
    "si-lstm-vel": dict(social=True, pvi=False, rel_vel=True,
                        description="SI-LSTM whose interaction inputs add relative velocity to relative position."),
    "si-pvi-lstm-vel": dict(social=True, pvi=True, rel_vel=True,
                            description="SI-PVI-LSTM whose interaction inputs add relative velocity to relative "
                                        "position."),
}


class LSTMPredictor(ContractModel):
    def __init__(self, name: str, social: bool, pvi: bool, description: str = "", rel_vel: bool = False,
                 embed: int = 16, hidden: int = 48, inter: int = 16, neighbours: int = 0,
                 vehicle_neighbours: int = 0):
        super().__init__()
        self.name, self.description = name, description
        self.social, self.pvi, self.rel_vel = social, pvi, rel_vel
        self.embed_dim, self.hidden, self.inter = embed, hidden, inter
        self.uses_social, self.uses_vehicles = social, pvi
        self.neighbours = neighbours if social else 0  # 0: all (interactions.nearest)
        self.vehicle_neighbours = vehicle_neighbours if pvi else 0
        self.embed = mlp([2, embed], final_activation=True)
        self.encoder = nn.LSTMCell(embed, hidden)
        context = hidden
        if social:
            self.si = SocialMaxPool(inter, inter, rel_vel, self.neighbours)
            context += inter
        if pvi:
            self.pvi_net = PVIExtractor(inter, inter, rel_vel, self.vehicle_neighbours)
            context += inter
        self.init_h = nn.Sequential(nn.Linear(context, hidden), nn.Tanh())
        self.decoder = nn.LSTMCell(embed, hidden)
        self.out = nn.Linear(hidden, 5)

    def config(self) -> dict:
        return dict(name=self.name, social=self.social, pvi=self.pvi, description=self.description,
                    rel_vel=self.rel_vel, embed=self.embed_dim, hidden=self.hidden, inter=self.inter,
                    neighbours=self.neighbours, vehicle_neighbours=self.vehicle_neighbours)

    def encode(self, ped_obs, ped_mask, veh_obs, veh_mask) -> tuple[torch.Tensor, torch.Tensor]:
        """Decoder initial state h [B,N,H] and the last observed displacement [B,N,2]."""
        b, n = ped_mask.shape
        disp, _ = displacements(ped_obs)  # [B,N,8,2]
        x = self.embed(disp).reshape(b * n, disp.shape[2], -1)
        h = torch.zeros(b * n, self.hidden, dtype=ped_obs.dtype, device=ped_obs.device)
        c = torch.zeros_like(h)
        for t in range(x.shape[1]):
            h, c = self.encoder(x[:, t], (h, c))
        parts = [h.reshape(b, n, -1)]
        last, last_v = ped_obs[:, :, -1], disp[:, :, -1]
        if self.social:
            parts.append(self.si(last, last_v, ped_mask))
        if self.pvi:
            vdisp, _ = displacements(veh_obs, veh_mask)
            parts.append(self.pvi_net(last[:, :, None], last_v[:, :, None], veh_obs[:, :, -1:], vdisp[:, :, -1:],
                                      veh_mask[:, :, -1:])[:, :, 0])
        return self.init_h(torch.cat(parts, -1)), last_v

    def forward(self, ped_obs, ped_mask, veh_obs, veh_mask, noise):
        b, s, n, _ = noise.shape
        h0, last_v = self.encode(ped_obs, ped_mask, veh_obs, veh_mask)
        z = noise.reshape(b, s, n, PRED_LEN, 2)
        h = h0[:, None].expand(b, s, n, self.hidden).reshape(b * s * n, self.hidden)
        c = torch.zeros_like(h)
        prev = last_v[:, None].expand(b, s, n, 2).reshape(b * s * n, 2)
        zs = z.reshape(b * s * n, PRED_LEN, 2)
        steps = []
        for t in range(PRED_LEN):
            h, c = self.decoder(self.embed(prev), (h, c))
            g = Gaussian2d(self.out(h)[:, None])  # [R,1,5] viewed as [B=R, N=1]
            prev = g.sample(zs[:, None, None, t])[:, 0, 0]  # [R,2]
            steps.append(prev)
        disp = torch.stack(steps, 1).reshape(b, s, n, PRED_LEN, 2)
        pred = ped_obs[:, None, :, -1:, :] + torch.cumsum(disp, dim=3)
        if not self.pvi:
            pred = pred + tie(veh_obs) + tie(veh_mask)
        if not self.social:
            pred = pred + tie(ped_mask)
        return pred

    def loss(self, ped_obs, ped_mask, veh_obs, veh_mask, ped_fut):
        b, n = ped_mask.shape
        h, last_v = self.encode(ped_obs, ped_mask, veh_obs, veh_mask)
        target = future_displacements(ped_obs, ped_fut)  # [B,N,12,2]
        h = h.reshape(b * n, -1)
        c = torch.zeros_like(h)
        inputs = torch.cat([last_v[:, :, None], target[:, :, :-1]], 2).reshape(b * n, PRED_LEN, 2)
        outs = []
        for t in range(PRED_LEN):
            h, c = self.decoder(self.embed(inputs[:, t]), (h, c))
            outs.append(self.out(h))
        g = Gaussian2d(torch.stack(outs, 1).reshape(b, n, PRED_LEN, 5))
        return masked_nll(g, target, ped_mask)
