"""The convolutional family: a Social-STGCNN backbone (graph aggregation, temporal convolution, CNN
time-extrapolator, bivariate Gaussian output) with interchangeable interaction streams.

Per pedestrian i and observed step t the front end builds
  e_t^i  = phi(dX_t^i; W_e)                          spatial embedding of the own displacement
  f_t^i  = sum_k A_t^ik e_t^k                         spatial + social aggregation, A from `social`:
             "none"    A = I (each pedestrian alone)
             "graph"   Social-STGCNN's kernel 1/|dX^i - dX^k| on displacements, self loops, normalised
                       Laplacian I - D^-1/2 A D^-1/2 (as the authors' code)
             "learned" Social-IWSTCNN-style weights: softmax over real k of MLP(phi(X^k - X^i; W_r); W_s)
  v_t^i  = sum_j a_t^ij m_t^j                         the PVI stream (when `pvi`):
             m_t^j  = phi(dV_t^j; W_m)                 vehicle movement state
             a_t^ij = sigmoid(MLP(phi(V^j - X^i; W_d); W_a)) * observed_t^j
With `neighbours` = k and `vehicle_neighbours` = k_v (contract v1.2, issue 31) the learned weights run over the
pedestrian itself and its k nearest pedestrians only, and the PVI sum over its k_v nearest vehicles
(interactions.nearest): N·k pairs instead of N². [f, v] goes through the backbone, whose temporal block adds a
residual from the pedestrian's own displacement (as Social-STGCNN's ST-GCN block does from its input). Every
convolution spans time and features only (kernel 1 across pedestrians), so forecasts do not depend on the order in
which pedestrians are listed.

How the S samples are drawn from the backbone's output (`sampler`; K, the noise dimension, is per model):
  "step"   the published way: a bivariate Gaussian N(mu_t, Sigma_t) per future displacement, each step drawn from its
           own standard normal pair (K = 24), independently of the other steps. Trained with the Gaussian NLL.
  "corr"   the same per-step Gaussians, but the 12 normal pairs are first mixed over time by a learned lower-
           triangular 12 x 12 matrix C with unit-norm rows (z'_t = sum_u C_tu z_u, per axis), so each step keeps its
           marginal N(mu_t, Sigma_t) while the steps of one sample are correlated: an early deviation persists and
           samples spread into paths (K = 24). Trained with the joint NLL of the 12 displacements, whose whitened
           residuals have covariance C C^T. C starts as the identity (= "step").
  "latent" a per-sample latent z (K = LATENT_DIM) decoded, with the backbone's 12 x 5 outputs of the pedestrian,
           into all 12 displacements at once by an MLP (residual on the backbone's mu). Trained with the variety
           loss of Social-GAN: per pedestrian, the smallest average displacement error over VARIETY_K samples.
  "world"  the "latent" decoder, but z is one draw per sample of the scene, shared by all its pedestrians
           (contract v1.1: `pedcast.scene_noise_dim` = K, so the service sends the same noise row to every
           pedestrian of a sample): sample s of every pedestrian is one world. Each pedestrian's z is still N(0, I),
           so the per-pedestrian variety loss sees what "latent" sees; beside it, `scene_weight` times the scene's
           variety loss (the smallest mean ADE of the scene's pedestrians over VARIETY_K worlds) makes a world
           coherent, and `collision_weight` times a hinge on pedestrians of one world closer than COLLISION_M at
           the same step keeps them from walking through each other.
"""
from __future__ import annotations

import torch
from torch import nn

from ..contract import OBS_LEN, PRED_LEN, ContractModel, tie
from ..geometry import (
    Gaussian2d,
    accumulate,
    displacements,
    future_displacements,
    masked_nll,
    safe_norm,
)
from ..interactions import gather_agents, mlp, nearest_pedestrians, pair_inputs, pair_mlp, pairs
from ..interactions import pvi as pvi_features

GAUSSIAN_PARAMS = 5
SAMPLERS = ("step", "corr", "latent", "world")
LATENT_DIM = 16
LATENT_HIDDEN = 64
VARIETY_K = 20
COLLISION_M = 0.3  # src/joint.rs BODY_OVERLAP_M: closer, two bodies overlap (rare in the truth)

CONV_MODELS: dict[str, dict] = {
    "conv": dict(social="none", pvi=False,
                 description="Social-STGCNN TCN + time-extrapolator backbone on each pedestrian alone."),
    "social-stgcnn": dict(social="graph", pvi=False,
                          description="Social-STGCNN: graph kernel 1/|dv| on displacements, TCN, 5-layer "
                                      "time-extrapolator; kernel 1 across pedestrians."),
    "social-iwstcnn": dict(social="learned", pvi=False,
                           description="Social-IWSTCNN: backbone with learned social interaction weights."),
    "pvi-conv": dict(social="none", pvi=True,
                     description="Conv backbone plus the pedestrian-vehicle interaction (PVI) stream."),
    "si-pvi-conv": dict(social="learned", pvi=True,
                        description="Social interaction weights plus the PVI extractor on the conv backbone "
                                    "(the paper's proposed convolutional model)."),
}


class ConvPredictor(ContractModel):
    def __init__(self, name: str, social: str, pvi: bool, description: str = "", rel_vel: bool = False,
                 width: int = GAUSSIAN_PARAMS, hidden: int = 32, txp_layers: int = 5, dropout: float = 0.0,
                 sampler: str = "step", latent: int = LATENT_DIM, scene_weight: float = 0.0,
                 collision_weight: float = 0.0, neighbours: int = 0, vehicle_neighbours: int = 0):
        super().__init__()
        if social not in ("none", "graph", "learned"):
            raise ValueError(f"social must be none, graph or learned, not {social!r}")
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {', '.join(SAMPLERS)}, not {sampler!r}")
        self.name, self.description = name, description
        self.social, self.pvi, self.rel_vel = social, pvi, rel_vel
        self.width, self.hidden, self.txp_layers, self.dropout_p = width, hidden, txp_layers, dropout
        self.uses_social = social != "none"
        self.uses_vehicles = pvi
        if neighbours and social != "learned":
            raise ValueError("neighbours needs the learned social weights")
        if vehicle_neighbours and not pvi:
            raise ValueError("vehicle_neighbours needs the PVI stream")
        self.neighbours, self.vehicle_neighbours = neighbours, vehicle_neighbours  # 0: all (interactions.nearest)
        # its file is given them (contract v1.3): in a crowd the in-graph choice was N² distances and a TopK each
        self.neighbour_input = bool(neighbours or vehicle_neighbours)
        rel_in = pair_inputs(rel_vel)
        # Social-STGCNN's graph convolution embeds linearly; the paper's phi is a ReLU embedding
        self.embed = nn.Linear(2, width) if social == "graph" else mlp([2, width], final_activation=True)
        if social == "learned":
            self.social_weights = mlp([rel_in, hidden, hidden, 1])
        if pvi:
            self.vehicle_state = mlp([2, width], final_activation=True)
            self.vehicle_weights = mlp([rel_in, hidden, hidden, 1])
        in_ch = width * (2 if pvi else 1)
        self.tcn_act = nn.PReLU()
        self.tcn = nn.Conv2d(in_ch, width, (3, 1), padding=(1, 0))
        # As in Social-STGCNN's ST-GCN block, the residual comes from the pedestrian's own input, before any
        # aggregation: a pedestrian's own motion reaches the time-extrapolator however its neighbours are weighted.
        self.tcn_res = nn.Conv2d(2, width, 1)
        self.tcn_out = nn.PReLU()
        self.drop = nn.Dropout(dropout)
        # time-extrapolator: observed steps are the channels, (features, pedestrians) the image; kernel 1 on peds
        self.txp = nn.ModuleList([nn.Conv2d(OBS_LEN, PRED_LEN, (3, 1), padding=(1, 0))] +
                                 [nn.Conv2d(PRED_LEN, PRED_LEN, (3, 1), padding=(1, 0))
                                  for _ in range(txp_layers - 1)])
        self.txp_act = nn.ModuleList([nn.PReLU() for _ in range(txp_layers - 1)])
        self.head = nn.Linear(width, GAUSSIAN_PARAMS) if width != GAUSSIAN_PARAMS else nn.Identity()
        # the sampler's own parameters come last, so that the backbone starts from the same weights for a seed
        self.sampler, self.latent = sampler, latent
        if sampler == "corr":
            self.time_mix = nn.Parameter(torch.zeros(PRED_LEN, PRED_LEN))  # below the diagonal: C's free entries
            self.time_log_diag = nn.Parameter(torch.zeros(PRED_LEN))
        self.scene_weight, self.collision_weight = scene_weight, collision_weight
        if sampler in ("latent", "world"):
            self.noise_dim = latent
            self.scene_noise_dim = latent if sampler == "world" else 0
            self.joint = sampler == "world"
            self.decoder = mlp([PRED_LEN * GAUSSIAN_PARAMS + latent, LATENT_HIDDEN, LATENT_HIDDEN, PRED_LEN * 2])

    def config(self) -> dict:
        return dict(name=self.name, social=self.social, pvi=self.pvi, description=self.description,
                    rel_vel=self.rel_vel, width=self.width, hidden=self.hidden, txp_layers=self.txp_layers,
                    dropout=self.dropout_p, sampler=self.sampler, latent=self.latent,
                    scene_weight=self.scene_weight, collision_weight=self.collision_weight,
                    neighbours=self.neighbours, vehicle_neighbours=self.vehicle_neighbours)

    # ------------------------------------------------------------------------------------------ streams

    def _adjacency(self, ped_obs, ped_mask, disp) -> torch.Tensor:
        """A [B,T,N,N] over real pedestrians (rows of padded pedestrians are unused)."""
        b, n = ped_mask.shape
        pair_mask = (ped_mask[:, :, None] * ped_mask[:, None, :])[:, None]  # [B,1,N,N]
        eye = torch.eye(n, dtype=ped_obs.dtype, device=ped_obs.device)
        if self.social == "graph":
            d = disp.transpose(1, 2)  # [B,T,N,2]
            dist = safe_norm(d[:, :, :, None] - d[:, :, None, :], eps=0.0)
            kernel = torch.where(dist > 1e-6, 1.0 / dist.clamp(min=1e-6), torch.zeros_like(dist))
            a = (kernel * (1 - eye) + eye) * pair_mask  # self loop of weight 1, as in Social-STGCNN
            # the authors' code normalises with networkx's normalised Laplacian, I - D^-1/2 A D^-1/2 (degrees
            # counting the self loop): a high-pass operator; the residual above carries the pedestrian's own motion
            inv = a.sum(-1).clamp(min=1e-6).rsqrt()
            return eye * pair_mask - inv[..., :, None] * a * inv[..., None, :]
        pos = ped_obs.permute(3, 0, 2, 1)  # [2,B,T,N]: coordinate-first, time-major, as A is
        rel = pairs(pos, pos)  # [2,B,T,N,N], entry i,k = X^k - X^i
        rel_v = pairs(disp.permute(3, 0, 2, 1), disp.permute(3, 0, 2, 1)) if self.rel_vel else None
        logits = pair_mlp(self.social_weights, rel, rel_v)[0]  # [B,T,N,N]
        logits = logits.masked_fill(pair_mask < 0.5, -1e4)
        return torch.softmax(logits, -1) * pair_mask

    def _nearest_social(self, ped_obs, ped_mask, disp, e) -> torch.Tensor:
        """sum_k A_t^ik e_t^k [B,N,T,W] over the pedestrian itself and its `neighbours` nearest real pedestrians at
        the last observed step (the softmax over them alone), at every step given (interactions.nearest)."""
        idx, keep = nearest_pedestrians(ped_obs[:, :, -1], ped_mask, self.neighbours + 1)  # [B,N,W], itself 1st
        own = torch.cat([ped_obs, disp], -1)  # [B,N,T,4]
        near = gather_agents(torch.cat([own, e], -1), idx)  # one Gather: [B,N,W,T,4+W_e]
        rel = (near[..., :4] - own[:, :, None]).permute(4, 0, 1, 2, 3)  # [4,B,N,W,T]: position, displacement
        logits = pair_mlp(self.social_weights, rel[:2], rel[2:] if self.rel_vel else None)[0]  # [B,N,W,T]
        keep = keep * ped_mask[:, :, None]  # a padded pedestrian's row is 0, as in `_adjacency`
        a = torch.softmax(logits.masked_fill(keep[..., None] < 0.5, -1e4), 2) * keep[..., None]
        return (a[..., None] * near[..., 4:]).sum(2)

    # ------------------------------------------------------------------------------------------ model

    def backbone(self, ped_obs, ped_mask, veh_obs, veh_mask) -> torch.Tensor:
        """The backbone's per-step output raw [B,N,12,5] (see Gaussian2d for the meaning of the 5)."""
        disp, _ = displacements(ped_obs)  # [B,N,T,2]
        e = self.embed(disp)  # [B,N,T,W]
        if self.social == "none":
            f = e
        elif self.social == "learned":
            # At t = 0 every displacement is zero, so e_0^k is the same vector for all k and, the learned weights
            # of a real pedestrian summing to 1 over real k, f_0^i = e_0^i (0 for a padded one): the weights of the
            # first step are never computed (1/8 of the pairs; issue 10).
            if self.neighbours:
                rest = self._nearest_social(ped_obs[:, :, 1:], ped_mask, disp[:, :, 1:], e[:, :, 1:])
            else:
                a = self._adjacency(ped_obs[:, :, 1:], ped_mask, disp[:, :, 1:])  # [B,T-1,N,N]
                rest = torch.matmul(a, e[:, :, 1:].transpose(1, 2)).transpose(1, 2)  # sum_k A_t^ik e_t^k
            f = torch.cat([e[:, :, :1] * ped_mask[:, :, None, None], rest], 2)
        else:
            a = self._adjacency(ped_obs, ped_mask, disp)  # [B,T,N,N]
            f = torch.matmul(a, e.transpose(1, 2)).transpose(1, 2)  # sum_k A_t^ik e_t^k, [B,N,T,W]
        if self.pvi:
            vdisp, _ = displacements(veh_obs, veh_mask)
            v = pvi_features(self.vehicle_state, self.vehicle_weights, self.rel_vel, ped_obs, disp, veh_obs, vdisp,
                             veh_mask, self.vehicle_neighbours)
            h = torch.cat([f, v], -1)
        else:
            h = f
        x = h.permute(0, 3, 2, 1)  # [B,C,T,N]
        x = self.tcn_out(self.tcn(self.tcn_act(x)) + self.tcn_res(disp.permute(0, 3, 2, 1)))
        x = self.drop(x)
        y = x.permute(0, 2, 1, 3)  # [B,T_obs,C,N]: time as channels
        y = self.txp_act[0](self.txp[0](y))
        for conv, act in zip(self.txp[1:-1], self.txp_act[1:], strict=True):
            y = act(conv(y)) + y
        y = self.txp[-1](y)  # [B,12,C,N]
        return self.head(y.permute(0, 3, 1, 2))  # [B,N,12,5]

    def gaussian(self, ped_obs, ped_mask, veh_obs, veh_mask) -> Gaussian2d:
        return Gaussian2d(self.backbone(ped_obs, ped_mask, veh_obs, veh_mask))

    # ------------------------------------------------------------------------------------------ samplers

    def time_correlation(self) -> torch.Tensor:
        """C [12,12] of the "corr" sampler: lower triangular, positive diagonal, rows of unit norm."""
        eye = torch.eye(PRED_LEN, dtype=self.time_mix.dtype, device=self.time_mix.device)
        lower = torch.tril(self.time_mix, -1) + eye * torch.exp(self.time_log_diag)[:, None]
        return lower / lower.norm(dim=1, keepdim=True)

    def _latent_displacements(self, raw: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """raw [B,N,12,5], z [B,S,N,K] -> displacements [B,S,N,12,2]."""
        b, s, n, k = z.shape
        feats = raw.reshape(b, 1, n, PRED_LEN * GAUSSIAN_PARAMS).expand(b, s, n, PRED_LEN * GAUSSIAN_PARAMS)
        out = self.decoder(torch.cat([feats, z], -1)).reshape(b, s, n, PRED_LEN, 2)
        return raw[:, None, :, :, 0:2] + out

    def sample_displacements(self, raw: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Displacements [B,S,N,12,2] from the backbone's raw [B,N,12,5] and the contract's noise [B,S,N,K]."""
        if self.sampler in ("latent", "world"):
            return self._latent_displacements(raw, noise)
        b, s, n, _ = noise.shape
        z = noise.reshape(b, s, n, PRED_LEN, 2)
        if self.sampler == "corr":
            z = torch.einsum("tu,bsnuc->bsntc", self.time_correlation(), z)
        return Gaussian2d(raw).sample(z)

    def forward(self, ped_obs, ped_mask, veh_obs, veh_mask, noise):
        raw = self.backbone(ped_obs, ped_mask, veh_obs, veh_mask)
        pred = accumulate(ped_obs[:, :, -1], self.sample_displacements(raw, noise))
        if not self.pvi:
            pred = pred + tie(veh_obs) + tie(veh_mask)
        if self.social == "none":
            pred = pred + tie(ped_mask)
        return pred

    def loss(self, ped_obs, ped_mask, veh_obs, veh_mask, ped_fut):
        return self.loss_from_raw(self.backbone(ped_obs, ped_mask, veh_obs, veh_mask), ped_obs, ped_mask, ped_fut)

    def loss_from_raw(self, raw, ped_obs, ped_mask, ped_fut):
        """The training loss of the sampler, given the backbone's raw [B,N,12,5]."""
        target = future_displacements(ped_obs, ped_fut)
        if self.sampler == "step":
            return masked_nll(Gaussian2d(raw), target, ped_mask)
        if self.sampler == "corr":
            return self.correlated_nll(Gaussian2d(raw), target, ped_mask)
        b, n = ped_mask.shape
        if self.sampler == "world":
            z = torch.randn(b, VARIETY_K, 1, self.latent, dtype=raw.dtype, device=raw.device).expand(-1, -1, n, -1)
        else:
            z = torch.randn(b, VARIETY_K, n, self.latent, dtype=raw.dtype, device=raw.device)
        pos = torch.cumsum(self._latent_displacements(raw, z), 3)  # [B,K,N,12,2] relative to the last position
        ade = safe_norm(pos - torch.cumsum(target, 2)[:, None]).mean(-1)  # [B,K,N]
        real = ped_mask.sum().clamp(min=1)
        loss = (ade.min(1).values * ped_mask).sum() / real
        if self.sampler == "world":
            loss = loss + self.scene_weight * self.world_variety(ade, ped_mask) / real
            loss = loss + self.collision_weight * self.overlap(ped_obs[:, :, -1], pos, ped_mask) / real
        return loss

    @staticmethod
    def world_variety(ade: torch.Tensor, ped_mask: torch.Tensor) -> torch.Tensor:
        """Per scene, its pedestrians' ADE summed in the world where their mean is smallest; ade [B,K,N]."""
        return (ade * ped_mask[:, None]).sum(-1).min(1).values.sum()

    @staticmethod
    def overlap(last: torch.Tensor, pos: torch.Tensor, ped_mask: torch.Tensor) -> torch.Tensor:
        """By how much pairs of real pedestrians of one world come closer than COLLISION_M, summed over pairs and
        steps, averaged over the worlds (per pedestrian of a pair: each pair counts twice); pos [B,K,N,12,2]
        relative to last [B,N,2]."""
        at = last[:, None, :, None] + pos  # [B,K,N,12,2]
        d = safe_norm(at[:, :, :, None] - at[:, :, None, :])  # [B,K,N,N,12]
        others = 1 - torch.eye(ped_mask.shape[1], dtype=pos.dtype, device=pos.device)
        pair = ped_mask[:, :, None] * ped_mask[:, None, :] * others
        return (torch.relu(COLLISION_M - d) * pair[:, None, :, :, None]).sum() / pos.shape[1]

    def correlated_nll(self, g: Gaussian2d, target: torch.Tensor, ped_mask: torch.Tensor) -> torch.Tensor:
        """The joint NLL of the 12 displacements under the "corr" sampler, per step (divided by 12, so that it
        equals masked_nll when C = I), averaged over real pedestrians."""
        one_m = 1 - g.rho ** 2
        z0 = (target[..., 0] - g.mu[..., 0]) / g.sigma[..., 0]
        z1 = ((target[..., 1] - g.mu[..., 1]) / g.sigma[..., 1] - g.rho * z0) / torch.sqrt(one_m)
        c = self.time_correlation()
        eye = torch.eye(PRED_LEN, dtype=c.dtype, device=c.device)
        u = torch.linalg.solve_triangular(c, torch.stack([z0, z1], -1), upper=False)  # [B,N,12,2]
        log_det = torch.log(g.sigma[..., 0] * g.sigma[..., 1]) + 0.5 * torch.log(one_m)  # [B,N,12]
        nll = 0.5 * (u ** 2).sum(-1) + log_det + 2 * torch.log((c * eye).sum(-1))  # [B,N,12]
        return (nll.mean(-1) * ped_mask).sum() / ped_mask.sum().clamp(min=1)
