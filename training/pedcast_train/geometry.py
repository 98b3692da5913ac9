"""Relative quantities the models see (never absolute positions), and the bivariate Gaussian they predict."""
from __future__ import annotations

import torch


def safe_norm(x: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Euclidean norm over the last axis with a finite gradient at zero (coincident agents, self pairs)."""
    return torch.sqrt((x * x).sum(-1) + eps)


def displacements(pos: torch.Tensor, mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-step displacement pos[t] - pos[t-1] over axis -2 (zero at the first step), and where it is defined:
    pos [..., T, 2], mask [..., T] (1 = observed) -> (disp [..., T, 2], valid [..., T])."""
    disp = torch.cat([torch.zeros_like(pos[..., :1, :]), pos[..., 1:, :] - pos[..., :-1, :]], -2)
    if mask is None:
        return disp, torch.ones_like(pos[..., 0])
    valid = torch.cat([torch.zeros_like(mask[..., :1]), mask[..., 1:] * mask[..., :-1]], -1)
    return disp * valid[..., None], valid


def relative_positions(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """b - a for every pair: a [B,N,T,2], b [B,M,T,2] -> [B,N,M,T,2] (entry i, j is b_j - a_i)."""
    return b[:, None] - a[:, :, None]


class Gaussian2d:
    """Bivariate Gaussian over per-step displacements: mu [...,2], sigma [...,2] > 0, rho [...] in (-1, 1)."""

    def __init__(self, raw: torch.Tensor):
        """raw [..., 5] = (mu_x, mu_y, log sigma_x, log sigma_y, atanh-ish rho), as predicted."""
        self.mu = raw[..., 0:2]
        self.sigma = torch.exp(raw[..., 2:4].clamp(-6.0, 3.0))
        self.rho = torch.tanh(raw[..., 4]) * 0.995  # keep 1 - rho^2 away from zero

    def nll(self, target: torch.Tensor) -> torch.Tensor:
        z = (target - self.mu) / self.sigma
        one_m = 1 - self.rho ** 2
        q = (z[..., 0] ** 2 + z[..., 1] ** 2 - 2 * self.rho * z[..., 0] * z[..., 1]) / one_m
        return 0.5 * q + torch.log(self.sigma[..., 0] * self.sigma[..., 1]) + 0.5 * torch.log(one_m)

    def sample(self, z: torch.Tensor) -> torch.Tensor:
        """Displacements from standard normal pairs z [B,S,N,T,2]; parameters broadcast as [B,1,N,T,...]."""
        mu, sigma, rho = self.mu[:, None], self.sigma[:, None], self.rho[:, None]
        dx = mu[..., 0] + sigma[..., 0] * z[..., 0]
        dy = mu[..., 1] + sigma[..., 1] * (rho * z[..., 0] + torch.sqrt(1 - rho ** 2) * z[..., 1])
        return torch.stack([dx, dy], -1)


def accumulate(last: torch.Tensor, disp: torch.Tensor) -> torch.Tensor:
    """Absolute positions from the last observed position last [B,N,2] and displacements [B,S,N,T,2]."""
    return last[:, None, :, None, :] + torch.cumsum(disp, dim=3)


def future_displacements(ped_obs: torch.Tensor, ped_fut: torch.Tensor) -> torch.Tensor:
    """The 12 true future displacements, the first one from the last observed position:
    ped_obs [B,N,8,2], ped_fut [B,N,12,2] -> [B,N,12,2]."""
    return torch.cat([ped_obs[:, :, -1:], ped_fut], 2).diff(dim=2)


def masked_nll(g: Gaussian2d, target: torch.Tensor, ped_mask: torch.Tensor) -> torch.Tensor:
    """The training loss of the Gaussian families: the negative log-likelihood of the true displacements
    target [B,N,T,2] under g, averaged over the T steps of each pedestrian, then over the real pedestrians
    (ped_mask [B,N]); a scalar."""
    nll = g.nll(target).mean(-1)  # [B,N]
    return (nll * ped_mask).sum() / ped_mask.sum().clamp(min=1)
