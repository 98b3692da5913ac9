"""Issue 10: the faster formulations compute what the training forms did, within float32 rounding.

- the pairwise MLP (`interactions.pair_mlp`, channels first, the input scaling folded into the first layer) equals
  the MLP on `pair_features`;
- the conv family's learned adjacency and PVI stream (time-major pairs, the first step's weights skipped) equal the
  formulation the shipped files were exported from (written out here as the reference);
- the inference forms of the sequential family (`models.fast`) equal their training classes;
- `fast_export` reads the weights back from an exported file and re-exports a graph with the same answers;
on random scenes with padded pedestrians and vehicles, a lone pedestrian and an all-masked dummy vehicle.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from pedcast_train import models
from pedcast_train.contract import INPUTS
from pedcast_train.geometry import displacements, relative_positions
from pedcast_train.interactions import mlp, pair_features, pair_mlp, pairs
from pedcast_train.models.fast import fast_form

TOL = 1e-5


def scenes(k: int, seed: int = 0) -> list[tuple[torch.Tensor, ...]]:
    """(ped_obs, ped_mask, veh_obs, veh_mask, noise) batches: padded pedestrians and vehicles in a two-scene
    batch, a lone pedestrian with one all-masked vehicle (the contract's M = 0), and a crowded-ish scene."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for b, n, m, s in [(2, 6, 3, 5), (1, 1, 1, 4), (1, 25, 7, 3)]:
        steps = torch.arange(8, dtype=torch.float32)[:, None]
        ped = torch.randn(b, n, 1, 2, generator=g) * 4 + torch.randn(b, n, 1, 2, generator=g) * 0.5 * steps
        veh = torch.randn(b, m, 1, 2, generator=g) * 8 + torch.randn(b, m, 1, 2, generator=g) * 2.5 * steps
        ped_mask, veh_mask = torch.ones(b, n), torch.ones(b, m, 8)
        veh_mask[0, 0, :3] = 0  # a vehicle that enters late
        if b == 2:
            ped_mask[1, 4:] = 0
            veh_mask[1, 2:] = 0
        if n == 1:
            veh_mask[:] = 0
        out.append((ped, ped_mask, veh * veh_mask[..., None], veh_mask, torch.randn(b, s, n, k, generator=g)))
    return out


def randomise(model: torch.nn.Module, seed: int = 0) -> None:
    """Weights of a trained model's scale, not the init's (so that the interactions matter)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.25)


@pytest.mark.parametrize("rel_vel", [False, True])
def test_pair_mlp_equals_the_mlp_on_pair_features(rel_vel: bool):
    torch.manual_seed(0)
    net = mlp([5 if rel_vel else 3, 32, 32, 1])
    rel, vel = torch.randn(2, 3, 7, 7) * 5, torch.randn(2, 3, 7, 7)
    ref = net(pair_features(rel.movedim(0, -1), vel.movedim(0, -1) if rel_vel else None))[..., 0]
    got = pair_mlp(net, rel, vel if rel_vel else None)[0]
    torch.testing.assert_close(got, ref, atol=1e-5, rtol=1e-5)


def reference_backbone_front(model, ped_obs, ped_mask, veh_obs, veh_mask) -> torch.Tensor:
    """The learned adjacency and PVI stream as the shipped files were exported (pairs [B,N,N,T], einsum), i.e.
    h = [f, v] before the temporal convolution, [B,N,T,2W]."""
    disp, _ = displacements(ped_obs)
    e = model.embed(disp)
    b, n = ped_mask.shape
    pair_mask = (ped_mask[:, :, None] * ped_mask[:, None, :])[:, None]
    rel = relative_positions(ped_obs, ped_obs)
    rel_v = relative_positions(disp, disp) if model.rel_vel else None
    logits = model.social_weights(pair_features(rel, rel_v))[..., 0].permute(0, 3, 1, 2)
    a = torch.softmax(logits.masked_fill(pair_mask < 0.5, -1e4), -1) * pair_mask
    f = torch.einsum("btik,bktw->bitw", a, e)
    vdisp, _ = displacements(veh_obs, veh_mask)
    state = model.vehicle_state(vdisp) * veh_mask[..., None]
    vrel = veh_obs[:, None] - ped_obs[:, :, None]
    vrel_v = (vdisp[:, None] - disp[:, :, None]) if model.rel_vel else None
    w = torch.sigmoid(model.vehicle_weights(pair_features(vrel, vrel_v))[..., 0]) * veh_mask[:, None]
    return torch.cat([f, torch.einsum("bnmt,bmtw->bntw", w, state)], -1)


@pytest.mark.parametrize("name", ["si-pvi-conv", "si-pvi-conv-vel"])
def test_conv_streams_equal_the_exported_formulation(name: str):
    model = models.build(name).eval()
    randomise(model)
    captured = {}
    model.tcn_act.register_forward_hook(lambda mod, inp, out: captured.update(h=inp[0]))
    for ped_obs, ped_mask, veh_obs, veh_mask, noise in scenes(model.noise_dim):
        with torch.no_grad():
            model(ped_obs, ped_mask, veh_obs, veh_mask, noise)
            ref = reference_backbone_front(model, ped_obs, ped_mask, veh_obs, veh_mask)
        got = captured["h"].permute(0, 3, 2, 1)  # [B,C,T,N] -> [B,N,T,C]
        real = ped_mask > 0.5  # rows of padded pedestrians are meaningless
        torch.testing.assert_close(got[real], ref[real], atol=TOL, rtol=1e-5)


def pairs_reference(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.stack([b[c][..., None, :] - a[c][..., :, None] for c in range(a.shape[0])])


def test_pairs_are_b_minus_a():
    a, b = torch.randn(2, 3, 4), torch.randn(2, 3, 5)
    assert torch.equal(pairs(a, b), pairs_reference(a, b))


@pytest.mark.parametrize("name", ["lstm", "si-lstm", "si-pvi-lstm", "si-lstm-vel", "si-pvi-lstm-vel", "social-gan",
                                  "social-lstm"])
def test_inference_form_equals_training_form(name: str):
    model = models.build(name).eval()
    randomise(model, seed=1)
    fast = fast_form(model)
    assert fast is not model
    for inputs in scenes(model.noise_dim, seed=2):
        with torch.no_grad():
            ref, got = model(*inputs), fast(*inputs)
        assert got.shape == ref.shape
        real = inputs[1][:, None, :, None, None].expand_as(ref) > 0.5
        torch.testing.assert_close(got[real], ref[real], atol=TOL, rtol=1e-5)


MODELS_DIR = Path(__file__).resolve().parents[2] / "models"


@pytest.mark.parametrize("name", ["conv", "social-stgcnn"])
def test_fast_export_reads_back_the_weights_and_keeps_the_answers(name: str, tmp_path: Path):
    """On shipped files still in their first export (these two had nothing to gain): the weights read back give
    the file's answers in PyTorch, and the re-exported file keeps answers, metadata and signature."""
    import onnx
    import onnxruntime as ort

    from pedcast_train.fast_export import fast_export, load_shipped

    old = MODELS_DIR / f"{name}.onnx"
    model, meta = load_shipped(old)
    sess = ort.InferenceSession(str(old), providers=["CPUExecutionProvider"])
    for inputs in scenes(model.noise_dim, seed=4):
        with torch.no_grad():
            ref = model(*inputs).numpy()
        got = sess.run(["pred"], {key: v.numpy() for key, v in zip(INPUTS, inputs, strict=True)})[0]
        real = np.broadcast_to(inputs[1].numpy()[:, None, :, None, None] > 0.5, got.shape)
        assert np.abs(got - ref)[real].max() <= TOL
    new = tmp_path / f"{name}.onnx"
    worst, _, _ = fast_export(old, new)
    assert worst <= TOL
    assert {p.key: p.value for p in onnx.load(str(new)).metadata_props} == meta
    fresh = ort.InferenceSession(str(new), providers=["CPUExecutionProvider"])
    assert [i.name for i in fresh.get_inputs()] == list(INPUTS)
    assert [i.shape for i in fresh.get_inputs()] == [i.shape for i in sess.get_inputs()]


@pytest.mark.parametrize("name", ["si-pvi-conv-vel", "si-pvi-lstm"])
def test_pair_mlps_in_blocks_give_the_same_answers(name: str, tmp_path: Path):
    """chunking.py: with 4 blocks of at least 8 pairs, every scene below but the lone pedestrian runs its pairwise
    MLPs in blocks (P not a multiple of 4 in some: a narrower last block), with the answers of the whole graph."""
    import onnx
    import onnxruntime as ort

    from pedcast_train import chunking
    from pedcast_train.export import export

    model = fast_form(models.build(name))
    randomise(model, seed=2)
    whole, blocks = tmp_path / "whole.onnx", tmp_path / "blocks.onnx"
    export(model, whole, "test", blocks=False)
    proto = onnx.load(str(whole))
    chunking.chunk_pair_mlps(proto, blocks=4, min_block=8)
    onnx.save(proto, str(blocks))
    chains = chunking.find_chains(onnx.load(str(whole)).graph)
    chained = sum(n.op_type == "Gemm" for c in chains for n in c)
    assert len(chains) >= 2 and chained >= 2 * len(chains)  # the SI and PVI weights' MLPs at least
    before = [n.op_type for n in onnx.load(str(whole)).graph.node]
    after = [n.op_type for n in onnx.load(str(blocks)).graph.node]
    assert after.count("If") == len(chains) and after.count("Gemm") == before.count("Gemm") - chained
    splits = [n for node in onnx.load(str(blocks)).graph.node if node.op_type == "If"
              for branch in node.attribute for n in branch.g.node if n.op_type == "Split"]
    assert len(splits) == len(chains)
    a, b = (ort.InferenceSession(str(p), providers=["CPUExecutionProvider"]) for p in (whole, blocks))
    for inputs in scenes(model.noise_dim, seed=5):
        feeds = {key: v.numpy() for key, v in zip(INPUTS, inputs, strict=True)}
        assert np.abs(a.run(["pred"], feeds)[0] - b.run(["pred"], feeds)[0]).max() <= 1e-6
