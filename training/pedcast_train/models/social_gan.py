"""`social-gan`: Social-GAN (Gupta et al., CVPR 2018).

Generator: an LSTM encodes each pedestrian's observed displacements; the pooling module embeds the relative
positions of every pedestrian of the scene at the last observed step, concatenates each with that pedestrian's
encoding, passes it through an MLP and max-pools over the scene; an MLP of [encoding, pooled] plus a noise vector
of NOISE_DIM (K = 8 in the contract: one vector per pedestrian and sample, Social-GAN's "ped" noise) initialises an
LSTM decoder that outputs 12 displacements, fed back step by step. Pooling runs once, before decoding (Social-GAN's
SGAN-20V-20 setting; SGAN-P pools at every step). A sample is one noise vector: samples are real draws of the
generator.

Training (not exported): the variety loss (the best of VARIETY_K generated samples in L2, per pedestrian) plus
ADV_WEIGHT times the adversarial loss of a discriminator that encodes the full 20-step trajectory of a
pedestrian with an LSTM and classifies it real or generated.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..contract import PRED_LEN, ContractModel, tie
from ..geometry import displacements
from ..interactions import POSITION_SCALE, mlp

NOISE_DIM = 8
VARIETY_K = 8
ADV_WEIGHT = 0.1


class TrajectoryDiscriminator(nn.Module):
    def __init__(self, embed: int, hidden: int):
        super().__init__()
        self.hidden = hidden
        self.embed = mlp([2, embed], final_activation=True)
        self.encoder = nn.LSTMCell(embed, hidden)
        self.classify = mlp([hidden, hidden, 1])

    def forward(self, disp: torch.Tensor) -> torch.Tensor:
        """disp [R,20,2] displacements of whole trajectories -> logits [R]."""
        h = torch.zeros(disp.shape[0], self.hidden, dtype=disp.dtype, device=disp.device)
        c = torch.zeros_like(h)
        for t in range(disp.shape[1]):
            h, c = self.encoder(self.embed(disp[:, t]), (h, c))
        return self.classify(h)[:, 0]


class SocialGAN(ContractModel):
    uses_social = True
    noise_dim = NOISE_DIM

    def __init__(self, name: str = "social-gan", description: str = "", embed: int = 16, hidden: int = 32,
                 bottleneck: int = 32):
        super().__init__()
        self.name = name
        self.description = description or ("Social-GAN: LSTM encoder, max-pooling module, noise-conditioned LSTM "
                                           "decoder trained with adversarial and variety losses.")
        self.embed_dim, self.hidden, self.bottleneck = embed, hidden, bottleneck
        self.embed = mlp([2, embed], final_activation=True)
        self.encoder = nn.LSTMCell(embed, hidden)
        self.rel_embed = mlp([2, embed], final_activation=True)
        self.pool = mlp([embed + hidden, 64, bottleneck], final_activation=True)
        self.context = mlp([hidden + bottleneck, 64, hidden - NOISE_DIM], final_activation=True)
        self.decoder = nn.LSTMCell(embed, hidden)
        self.out = nn.Linear(hidden, 2)
        self.discriminator = TrajectoryDiscriminator(embed, hidden)

    def config(self) -> dict:
        return dict(name=self.name, description=self.description, embed=self.embed_dim, hidden=self.hidden,
                    bottleneck=self.bottleneck)

    def generator_parameters(self) -> list[nn.Parameter]:
        skip = {id(p) for p in self.discriminator.parameters()}
        return [p for p in self.parameters() if id(p) not in skip]

    def _context(self, ped_obs, ped_mask):
        b, n = ped_mask.shape
        disp, _ = displacements(ped_obs)
        x = self.embed(disp).reshape(b * n, disp.shape[2], -1)
        h = torch.zeros(b * n, self.hidden, dtype=ped_obs.dtype, device=ped_obs.device)
        c = torch.zeros_like(h)
        for t in range(x.shape[1]):
            h, c = self.encoder(x[:, t], (h, c))
        h = h.reshape(b, n, -1)
        last = ped_obs[:, :, -1]
        rel = (last[:, None] - last[:, :, None]) / POSITION_SCALE  # [B,N,N,2], entry i,k = X^k - X^i
        pair = torch.cat([self.rel_embed(rel), h[:, None].expand(b, n, n, self.hidden)], -1)
        pooled = (self.pool(pair) * ped_mask[:, None, :, None]).amax(2)  # ReLU outputs: 0 is the masked floor
        return self.context(torch.cat([h, pooled], -1)), disp[:, :, -1]

    def _decode(self, ctx, last_v, last_pos, z):
        """ctx [B,N,H-K], last_v, last_pos [B,N,2], z [B,S,N,K] -> positions [B,S,N,12,2]."""
        b, s, n, _ = z.shape
        h = torch.cat([ctx[:, None].expand(b, s, n, ctx.shape[-1]), z], -1).reshape(b * s * n, self.hidden)
        c = torch.zeros_like(h)
        prev = last_v[:, None].expand(b, s, n, 2).reshape(b * s * n, 2)
        steps = []
        for _ in range(PRED_LEN):
            h, c = self.decoder(self.embed(prev), (h, c))
            prev = self.out(h)
            steps.append(prev)
        disp = torch.stack(steps, 1).reshape(b, s, n, PRED_LEN, 2)
        return last_pos[:, None, :, None] + torch.cumsum(disp, 3)

    def forward(self, ped_obs, ped_mask, veh_obs, veh_mask, noise):
        ctx, last_v = self._context(ped_obs, ped_mask)
        return self._decode(ctx, last_v, ped_obs[:, :, -1], noise) + tie(veh_obs) + tie(veh_mask)

    def _generate(self, ped_obs, ped_mask, k: int) -> torch.Tensor:
        b, n = ped_mask.shape
        ctx, last_v = self._context(ped_obs, ped_mask)
        z = torch.randn(b, k, n, NOISE_DIM, dtype=ped_obs.dtype, device=ped_obs.device)
        return self._decode(ctx, last_v, ped_obs[:, :, -1], z)  # [B,k,N,12,2]

    @staticmethod
    def _trajectories(ped_obs, fut, ped_mask):
        """Displacements of the real pedestrians' 20-step trajectories: [R,20,2]."""
        full = torch.cat([ped_obs, fut], 2)
        disp, _ = displacements(full)
        return disp[ped_mask > 0.5]

    def loss(self, ped_obs, ped_mask, veh_obs, veh_mask, ped_fut):
        pred = self._generate(ped_obs, ped_mask, VARIETY_K)
        l2 = ((pred - ped_fut[:, None]) ** 2).sum(-1).mean(-1)  # [B,k,N]
        variety = (l2.min(1).values * ped_mask).sum() / ped_mask.sum().clamp(min=1)
        fake = self._trajectories(ped_obs, pred[:, 0], ped_mask)
        adv = F.binary_cross_entropy_with_logits(self.discriminator(fake), torch.ones(len(fake)))
        return variety + ADV_WEIGHT * adv

    def discriminator_loss(self, ped_obs, ped_mask, ped_fut) -> torch.Tensor:
        with torch.no_grad():
            pred = self._generate(ped_obs, ped_mask, 1)[:, 0]
        real = self.discriminator(self._trajectories(ped_obs, ped_fut, ped_mask))
        fake = self.discriminator(self._trajectories(ped_obs, pred, ped_mask))
        return (F.binary_cross_entropy_with_logits(real, torch.ones_like(real))
                + F.binary_cross_entropy_with_logits(fake, torch.zeros_like(fake)))
