"""Plan-aware forecasts (issue 43, contract v1.3): the convolutional family with a PVI-style extractor over the
vehicles' planned futures beside the one over their past.

forward(ped_obs, ped_mask, veh_obs, veh_mask, noise, veh_future, veh_future_mask): veh_future [B,M,12,2] are the
vehicles' positions at t0+0.4 … t0+4.8 s (the frame of veh_obs), veh_future_mask [B,M,12] is 1 where a position is
given (a plan). Per pedestrian i, vehicle j and future step k:
  c_k^i   = X_t0^i + k dX_t0^i                          the pedestrian's constant-velocity extrapolation
  d_k^ij  = P_k^j - c_k^i,  dv_k^ij = dP_k^j - dX_t0^i  where the car will be against where the pedestrian would be
            (dP_k^j the plan's displacement into step k, from the vehicle's t0 position for k = 1; 0 where a
            neighbour of the pair of steps is not given)
  [l, s]  = MLP(phi(d_k^ij, dv_k^ij))                   one pairwise MLP (interactions.pair_mlp): a weight logit and
                                                        a W_p-d pair state
  u_k^i   = sum_j sigmoid(l) s given_k^j                 pooled over vehicles, per step
  raw    += MLP(u_1..12^i)                               a residual on the backbone's 12 x 5 output (zero at init),
                                                        which the latent decoder reads as it reads the backbone's
"No plan = no information": veh_future is read only through Where(given, veh_future, 0), and every pair term is
multiplied by `given`, so with veh_future_mask all 0 u = 0 and the forecast is the same whatever veh_future holds. A
vehicle row with veh_mask all 0 but a plan (the planner's own vehicle, which the frames do not show) counts through
its plan alone (the past stream ignores it); a row with both masks all 0 adds exactly 0 to both streams (padding).
Sums over vehicles, per-pedestrian rows: the permutation guarantees hold as for the backbone.

The backbone and sampler are built first, exactly as the plan-blind twin's, so that a seed starts from the same
backbone weights; the plan modules come after.
"""
from __future__ import annotations

import torch
from torch import nn

from ..contract import PRED_LEN, no_plans
from ..geometry import accumulate
from ..interactions import mlp, pair_inputs, pair_mlp, pairs
from .conv import GAUSSIAN_PARAMS, ConvPredictor

# Training (train.py, `drop_plans`): each vehicle's true future is its plan, dropped with PLAN_DROP per vehicle and
# for every vehicle of a scene with PLAN_DROP_SCENE (so that the model forecasts without plans as well as a
# plan-blind one), and a planned vehicle's past is dropped with PAST_DROP (the planner's own vehicle, unseen in the
# frames).
PLAN_DROP, PLAN_DROP_SCENE, PAST_DROP = 0.5, 0.25, 0.15
PLAN_STATE = 8  # W_p: the pair state's width
PLAN_HIDDEN = 64  # the hidden width of the MLP from the 12 pooled steps to the residual


class PlanConvPredictor(ConvPredictor):
    uses_plans = True

    def __init__(self, name: str, plan_state: int = PLAN_STATE, plan_hidden: int = PLAN_HIDDEN, **config):
        super().__init__(name=name, **config)
        if not self.pvi or self.sampler not in ("latent", "world"):
            raise ValueError("the plan stream sits on a PVI backbone with the latent or world sampler")
        self.plan_state, self.plan_hidden = plan_state, plan_hidden
        self.plan_pairs = mlp([pair_inputs(True), self.hidden, self.hidden, 1 + plan_state])
        # Tanh, not ReLU: behind a last layer that starts at zero, Adam's first steps on tiny gradients killed
        # every ReLU unit of this MLP (a pilot run whose plans changed nothing)
        self.plan_out = nn.Sequential(nn.Linear(PRED_LEN * plan_state, plan_hidden), nn.Tanh(),
                                      nn.Linear(plan_hidden, PRED_LEN * GAUSSIAN_PARAMS))
        with torch.no_grad():  # starts as the plan-blind backbone
            self.plan_out[-1].weight.zero_()
            self.plan_out[-1].bias.zero_()

    def config(self) -> dict:
        return super().config() | dict(plan_state=self.plan_state, plan_hidden=self.plan_hidden)

    def plan_features(self, ped_obs, veh_obs, veh_mask, veh_future, veh_future_mask) -> torch.Tensor:
        """u [B,N,12,W_p]: the plans pooled over vehicles, per future step (module docstring)."""
        given = veh_future_mask  # [B,M,12]
        # no plan = no information: nothing of veh_future is read where its mask is 0 (not even an inf)
        fut = torch.where(given[..., None] > 0.5, veh_future, 0.0)
        seen = veh_mask[:, :, -1:]
        at_t0 = torch.where(seen[..., None] > 0.5, veh_obs[:, :, -1:], 0.0)
        pos, known = torch.cat([at_t0, fut], 2), torch.cat([seen, given], 2)  # [B,M,13,...], step 0 = t0
        vdisp = (pos[:, :, 1:] - pos[:, :, :-1]) * (known[:, :, 1:] * known[:, :, :-1])[..., None]  # [B,M,12,2]
        disp = ped_obs[:, :, -1] - ped_obs[:, :, -2]  # [B,N,2]
        steps = torch.arange(1, PRED_LEN + 1, dtype=ped_obs.dtype, device=ped_obs.device)[:, None]
        cv = ped_obs[:, :, -1:] + disp[:, :, None] * steps  # [B,N,12,2]
        cf = lambda x: x.permute(3, 0, 2, 1)  # noqa: E731  [B,A,12,2] -> [2,B,12,A]
        rel = pairs(cf(cv), cf(fut))  # d_k^ij [2,B,12,N,M]
        rel_v = vdisp.permute(3, 0, 2, 1)[:, :, :, None, :] - disp.permute(2, 0, 1)[:, :, None, :, None]
        h = pair_mlp(self.plan_pairs, rel, rel_v)  # [1+W_p,B,12,N,M]
        weight = torch.sigmoid(h[0]) * given.transpose(1, 2)[:, :, None]  # [B,12,N,M]
        return (h[1:] * weight).sum(-1).permute(1, 3, 2, 0)  # [B,N,12,W_p]

    def plan_backbone(self, ped_obs, ped_mask, veh_obs, veh_mask, veh_future=None, veh_future_mask=None):
        raw = self.backbone(ped_obs, ped_mask, veh_obs, veh_mask)  # [B,N,12,5]
        if veh_future is None or veh_future_mask is None:  # PyTorch callers without plans: mask all 0
            veh_future, veh_future_mask = no_plans(veh_obs)
        u = self.plan_features(ped_obs, veh_obs, veh_mask, veh_future, veh_future_mask)  # [B,N,12,W_p]
        return raw + self.plan_out(u.flatten(2)).unflatten(-1, (PRED_LEN, GAUSSIAN_PARAMS))

    def forward(self, ped_obs, ped_mask, veh_obs, veh_mask, noise, veh_future=None, veh_future_mask=None):
        raw = self.plan_backbone(ped_obs, ped_mask, veh_obs, veh_mask, veh_future, veh_future_mask)
        return accumulate(ped_obs[:, :, -1], self.sample_displacements(raw, noise))

    def loss(self, ped_obs, ped_mask, veh_obs, veh_mask, ped_fut, veh_future=None, veh_future_mask=None):
        raw = self.plan_backbone(ped_obs, ped_mask, veh_obs, veh_mask, veh_future, veh_future_mask)
        return self.loss_from_raw(raw, ped_obs, ped_mask, ped_fut)


def drop_plans(veh_obs: torch.Tensor, veh_mask: torch.Tensor, veh_fut: torch.Tensor, veh_fut_mask: torch.Tensor,
               g: torch.Generator, vehicle_p: float, scene_p: float, past_p: float
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Training plans from the true futures (issue 43): each vehicle's plan dropped with `vehicle_p`, every plan of
    a scene with `scene_p`, and the past of a vehicle that keeps its plan dropped with `past_p` (veh_mask zeroed:
    the planner's own vehicle, which the frames do not show). Returns (veh_obs, veh_mask, veh_future,
    veh_future_mask), drawn from `g` alone."""
    b, m = veh_mask.shape[0], veh_mask.shape[1]
    keep = (torch.rand(b, m, 1, generator=g) >= vehicle_p) & (torch.rand(b, 1, 1, generator=g) >= scene_p)
    fmask = veh_fut_mask * keep.to(veh_fut_mask.dtype)
    planned = fmask.sum(-1, keepdim=True) > 0
    blind = (torch.rand(b, m, 1, generator=g) < past_p) & planned
    vmask = veh_mask * (~blind).to(veh_mask.dtype)
    return veh_obs * vmask[..., None], vmask, veh_fut * fmask[..., None], fmask


def selection_score(ade: float, ade_plans: float) -> float:
    """What chooses a plan-aware model's epoch (train.py) and seed (seeds.best): the mean of its best-of-20 ADE
    without plans and with the true futures as plans, so that neither use is given up for the other."""
    return 0.5 * (ade + ade_plans)
