"""Inference forms of the sequential family (issue 10): the same weights and the same outputs as the training
classes (within float32 rounding; tests/test_fast_export.py), with far fewer nodes in the exported graph.

What makes the training form's graph slow at B = 1 is not arithmetic but node count (about 1,350 nodes for
`si-pvi-lstm-vel`, 3,200 for `social-lstm`, each costing onnxruntime a few µs whatever its size): every
nn.LSTMCell step becomes two Gemms, a Split and eight element-wise nodes, every `reshape(b * s * n, ...)` a chain
of Shape/Gather/Mul/Concat, and every Gaussian sample a dozen slices. Here:
- the encoders of `lstm`, `si-*lstm*` and `social-gan` run as one ONNX `LSTM` node over the 8 observed steps
  (nn.LSTM holding the LSTMCell's weights);
- a decoder step (and every Social-LSTM step) is `Cell`: one GEMM and 8 element-wise nodes (an ONNX `LSTM` node
  of sequence length 1 was slower: ~0.4 ms per call at R = 240 rows);
- the noise of all 12 steps is split once, and a sample is drawn with 14 nodes instead of ~20;
- shapes are written with -1 and constants, so no Shape arithmetic is left in the loop.

`fast_form(model)` returns the inference form of a training model (the model itself for families that need none).
"""
from __future__ import annotations

import torch
from torch import nn

from ..contract import PRED_LEN, ContractModel, tie
from ..geometry import displacements
from .lstm import LSTMPredictor
from .social_gan import SocialGAN
from .social_lstm import CELL, GRID, POOL_DIM, SocialLSTM


def lstm_from_cell(cell: nn.LSTMCell) -> nn.LSTM:
    """An nn.LSTM (one layer, sequence-first) with the cell's weights."""
    lstm = nn.LSTM(cell.input_size, cell.hidden_size)
    with torch.no_grad():
        lstm.weight_ih_l0.copy_(cell.weight_ih)
        lstm.weight_hh_l0.copy_(cell.weight_hh)
        lstm.bias_ih_l0.copy_(cell.bias_ih)
        lstm.bias_hh_l0.copy_(cell.bias_hh)
    return lstm


class Cell(nn.Module):
    """nn.LSTMCell's step as one GEMM over [x, h] (two or three accumulating GEMMs when the input comes in halves;
    biases pre-summed) and 8 element-wise nodes on [R, 4H] gates reordered (i, f, o, g), so that one Sigmoid covers
    three gates. For sequence length 1 this beats the ONNX LSTM node (~0.4 ms per call at R = 240 rows)."""

    def __init__(self, cell: nn.LSTMCell, split: int | None = None):
        super().__init__()
        hs = cell.hidden_size
        order = torch.cat([torch.arange(0, 2 * hs), torch.arange(3 * hs, 4 * hs), torch.arange(2 * hs, 3 * hs)])
        w_ih = cell.weight_ih.detach()[order]
        self.hidden = hs
        cols = [w_ih] if split is None else [w_ih[:, :split], w_ih[:, split:]]
        self.w_ih = nn.ParameterList([nn.Parameter(w.t().contiguous(), requires_grad=False) for w in cols])
        self.w_hh = nn.Parameter(cell.weight_hh.detach()[order].t().contiguous(), requires_grad=False)
        self.bias = nn.Parameter((cell.bias_ih + cell.bias_hh).detach()[order], requires_grad=False)

    def forward(self, xs: list[torch.Tensor], h: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """xs: the input [R, I] (or its two halves), h, c [R, H] -> h, c."""
        if len(xs) == 1:  # one GEMM over [x, h] (K = I + H) beats two smaller ones
            gates = torch.addmm(self.bias, torch.cat([xs[0], h], 1), torch.cat([self.w_ih[0], self.w_hh], 0))
        else:
            gates = torch.addmm(self.bias, h, self.w_hh)
            for x, w in zip(xs, self.w_ih, strict=True):
                gates = torch.addmm(gates, x, w)
        hs = self.hidden
        sig = torch.sigmoid(gates[:, : 3 * hs])
        i, f, o = torch.split(sig, hs, dim=1)
        c = f * c + i * torch.tanh(gates[:, 3 * hs:])
        return o * torch.tanh(c), c


def gaussian_step(raw: torch.Tensor, z0: torch.Tensor, z1: torch.Tensor) -> torch.Tensor:
    """geometry.Gaussian2d(raw).sample(z) for one step: raw [R,5], z0, z1 [R,1] -> displacement [R,2]."""
    mu, log_sigma, r = torch.split(raw, [2, 2, 1], dim=-1)
    sigma = torch.exp(log_sigma.clamp(-6.0, 3.0))
    rho = torch.tanh(r) * 0.995
    w = torch.cat([z0, rho * z0 + torch.sqrt(1 - rho * rho) * z1], -1)
    return mu + sigma * w


class FastLSTMPredictor(ContractModel):
    """LSTMPredictor's forward with the fused LSTM nodes (see the module docstring)."""

    def __init__(self, m: LSTMPredictor):
        super().__init__()
        self.m = m
        self.name, self.description, self.noise_dim = m.name, m.description, m.noise_dim
        self.uses_social, self.uses_vehicles, self.stochastic = m.uses_social, m.uses_vehicles, m.stochastic
        self.neighbours, self.vehicle_neighbours = m.neighbours, m.vehicle_neighbours  # contract v1.2
        self.encoder = lstm_from_cell(m.encoder)
        self.decoder = Cell(m.decoder)

    def forward(self, ped_obs, ped_mask, veh_obs, veh_mask, noise):
        m, hidden = self.m, self.m.hidden
        disp, _ = displacements(ped_obs)  # [B,N,8,2]
        x = m.embed(disp.reshape(-1, 2)).reshape(-1, disp.shape[2], m.embed_dim).transpose(0, 1)  # [8,BN,E]
        _, (h_enc, _) = self.encoder(x)  # [1,BN,H]
        parts = [h_enc[0].reshape(ped_obs.shape[0], -1, hidden)]
        last, last_v = ped_obs[:, :, -1], disp[:, :, -1]
        if m.social:
            parts.append(m.si(last, last_v, ped_mask))
        if m.pvi:
            vdisp, _ = displacements(veh_obs, veh_mask)
            parts.append(m.pvi_net(last[:, :, None], last_v[:, :, None], veh_obs[:, :, -1:], vdisp[:, :, -1:],
                                   veh_mask[:, :, -1:])[:, :, 0])
        h0 = m.init_h(torch.cat(parts, -1))  # [B,N,H]
        pred = rollout(m.embed, self.decoder, m.out, h0, last_v, ped_obs[:, :, -1], noise)
        if not m.pvi:
            pred = pred + tie(veh_obs) + tie(veh_mask)
        if not m.social:
            pred = pred + tie(ped_mask)
        return pred


def rollout(embed: nn.Module, decoder: Cell, out: nn.Module, h0: torch.Tensor, last_v: torch.Tensor,
            last_pos: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """The sampled autoregressive decoder of LSTMPredictor: h0 [B,N,H], last_v, last_pos [B,N,2], noise [B,S,N,24]
    -> positions [B,S,N,12,2]. Rows r = (b, s, n)."""
    hidden = h0.shape[-1]
    ones = torch.ones_like(noise[:, :, :, :1])  # [B,S,N,1]: broadcasts per-pedestrian tensors over samples
    h = (h0[:, None] * ones).reshape(-1, hidden)
    c = torch.zeros_like(h)
    prev = (last_v[:, None] * ones).reshape(-1, 2)
    z = torch.split(noise.reshape(-1, 2 * PRED_LEN), 1, dim=-1)  # 24 x [R,1]
    steps = []
    for t in range(PRED_LEN):
        h, c = decoder([embed(prev)], h, c)
        prev = gaussian_step(out(h), z[2 * t], z[2 * t + 1])
        steps.append(prev)
    disp = torch.stack(steps, 1)  # [R,12,2]
    return last_pos[:, None, :, None] + torch.cumsum(disp, 1).reshape(noise.shape[0], noise.shape[1], -1,
                                                                       PRED_LEN, 2)


class FastSocialGAN(ContractModel):
    """SocialGAN's forward (the generator) with the fused LSTM nodes."""

    def __init__(self, m: SocialGAN):
        super().__init__()
        self.m = m
        self.name, self.description, self.noise_dim = m.name, m.description, m.noise_dim
        self.uses_social, self.uses_vehicles, self.stochastic = m.uses_social, m.uses_vehicles, m.stochastic
        self.encoder = lstm_from_cell(m.encoder)
        self.decoder = Cell(m.decoder)

    def forward(self, ped_obs, ped_mask, veh_obs, veh_mask, noise):
        from ..interactions import POSITION_SCALE

        m = self.m
        b = ped_obs.shape[0]
        disp, _ = displacements(ped_obs)
        x = m.embed(disp.reshape(-1, 2)).reshape(-1, disp.shape[2], m.embed_dim).transpose(0, 1)
        _, (h_enc, _) = self.encoder(x)
        h = h_enc[0].reshape(b, -1, m.hidden)  # [B,N,H]
        last = ped_obs[:, :, -1]
        rel = (last[:, None] - last[:, :, None]) / POSITION_SCALE  # [B,N,N,2], entry i,k = X^k - X^i
        ones = torch.ones_like(rel[..., :1])  # [B,N,N,1]
        pair = torch.cat([m.rel_embed(rel), h[:, None] * ones], -1)
        pooled = (m.pool(pair) * ped_mask[:, None, :, None]).amax(2)
        ctx = m.context(torch.cat([h, pooled], -1))  # [B,N,H-K]
        s_ones = torch.ones_like(noise[:, :, :, :1])
        hd = torch.cat([ctx[:, None] * s_ones, noise], -1).reshape(-1, m.hidden)
        c = torch.zeros_like(hd)
        prev = (disp[:, None, :, -1] * s_ones).reshape(-1, 2)
        steps = []
        for _ in range(PRED_LEN):
            hd, c = self.decoder([m.embed(prev)], hd, c)
            prev = m.out(hd)
            steps.append(prev)
        out = torch.cumsum(torch.stack(steps, 1), 1).reshape(b, noise.shape[1], -1, PRED_LEN, 2)
        return last[:, None, :, None] + out + tie(veh_obs) + tie(veh_mask)


class FastSocialLSTM(ContractModel):
    """SocialLSTM's forward with fewer nodes per step: each pair's grid cell is looked up in a table over the 6 x 6
    cells around the grid (the outer ring meaning "outside"), pairs not pooled (outside, self, padded) get cell 16,
    and one Equal against the 16 cells gives the one-hot [R, N(i), 16, N(k)] directly in the layout of one batched
    matrix product with the projected neighbour states (instead of the mask products and the Einsum); the LSTM
    input weight is split by input half instead of concatenating; the cell is `Cell`."""

    def __init__(self, m: SocialLSTM):
        super().__init__()
        self.m = m
        self.name, self.description, self.noise_dim = m.name, m.description, m.noise_dim
        self.uses_social, self.uses_vehicles, self.stochastic = m.uses_social, m.uses_vehicles, m.stochastic
        self.encoder_cell = Cell(m.cell, split=m.embed_dim)
        self.register_buffer("cells", torch.arange(GRID * GRID, dtype=torch.float32))
        # (cx + 1) * 6 + (cy + 1) for cx, cy clipped to [-1, GRID] -> the cell cx * GRID + cy, or GRID * GRID
        ring = torch.full((GRID + 2, GRID + 2), GRID * GRID, dtype=torch.long)
        ring[1:-1, 1:-1] = torch.arange(GRID * GRID).reshape(GRID, GRID)
        self.register_buffer("table", ring.reshape(-1))
        self.register_buffer("to_ring", torch.tensor([[GRID + 2.0], [1.0]]))

    def _step(self, pos, disp, others, h, c):
        """pos, disp [R,N,2], others [R,N,N] bool (real neighbour k != i), h, c [R*N,H] -> h, c."""
        m = self.m
        r, n = pos.shape[0], pos.shape[1]
        rel = pos[:, None] - pos[:, :, None]  # [R,N,N,2], entry i,k = X^k - X^i
        cell_xy = torch.floor(rel / CELL + GRID / 2).clamp(-1.0, float(GRID))
        ring = (torch.matmul(cell_xy, self.to_ring)[..., 0] + (GRID + 3)).long()  # [R,N,N]
        index = torch.where(others, self.table[ring], GRID * GRID).to(pos.dtype)  # [R,N,N]
        onehot = (index[:, :, None, :] == self.cells[:, None]).to(pos.dtype)  # [R,N(i),G*G,N(k)]
        ph = m.pool_project(h).reshape(r, n, POOL_DIM)  # [R,N,P]
        # [R*N, G*G*P], input index g * P + p, as SocialLSTM pools
        social = torch.matmul(onehot.reshape(r, -1, n), ph).reshape(-1, GRID * GRID * POOL_DIM)
        pooled = m.pool_embed(social)
        return self.encoder_cell([m.embed(disp.reshape(-1, 2)), pooled], h, c)

    def forward(self, ped_obs, ped_mask, veh_obs, veh_mask, noise):
        m = self.m
        b, s = noise.shape[0], noise.shape[1]
        n = ped_obs.shape[1]
        eye = torch.eye(n, dtype=ped_obs.dtype, device=ped_obs.device)
        disp, _ = displacements(ped_obs)
        others = (ped_mask[:, None, :] * (1 - eye)) > 0.5  # [B,N,N]
        h = torch.zeros_like(ped_obs[:, :, 0, :1]).reshape(-1, 1) * torch.zeros(m.hidden)  # [B*N,H]
        c = h
        for t in range(ped_obs.shape[2]):
            h, c = self._step(ped_obs[:, :, t], disp[:, :, t], others, h, c)
        s_ones = torch.ones_like(noise[:, :, :, :1])  # [B,S,N,1]
        rows = lambda x: (x.reshape(b, 1, n, -1) * s_ones).reshape(b * s, n, -1)  # noqa: E731
        h, c = rows(h).reshape(-1, m.hidden), rows(c).reshape(-1, m.hidden)
        pos = rows(ped_obs[:, :, -1])
        others = (others[:, None] & (s_ones > 0)).reshape(b * s, n, n)
        z = torch.split(noise.reshape(-1, 2 * PRED_LEN), 1, dim=-1)
        out = []
        for t in range(PRED_LEN):
            d = gaussian_step(m.out(h), z[2 * t], z[2 * t + 1]).reshape(b * s, n, 2)
            pos = pos + d
            out.append(pos)
            if t + 1 < PRED_LEN:
                h, c = self._step(pos, d, others, h, c)
        pred = torch.stack(out, 2).reshape(b, s, n, PRED_LEN, 2)
        return pred + tie(veh_obs) + tie(veh_mask)


def fast_form(model: ContractModel) -> ContractModel:
    """The inference form of a training model (the model itself where its class already is the fast form)."""
    for cls, fast in ((LSTMPredictor, FastLSTMPredictor), (SocialGAN, FastSocialGAN), (SocialLSTM, FastSocialLSTM)):
        if isinstance(model, cls):
            return fast(model).eval()
    return model
