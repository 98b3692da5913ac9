"""The neighbourhood variants (issue 31): the k nearest agents of each pedestrian, selected inside the graph."""
import numpy as np
import onnxruntime as ort
import pytest
import torch

from pedcast_train import interactions, models
from pedcast_train.contract import INPUTS, example_inputs, metadata
from pedcast_train.export import export

NAMES = list(models.NEIGHBOURHOOD_VARIANTS)


def twins(name: str) -> tuple[torch.nn.Module, torch.nn.Module]:
    """The neighbourhood model and its full-pair twin with the same (random) weights."""
    torch.manual_seed(0)
    near = models.build(name).eval()
    config = dict(near.config(), neighbours=0, vehicle_neighbours=0)
    full = type(near)(**config).eval()
    full.load_state_dict(near.state_dict())
    return near, full


def crowd(n: int, m: int, k: int, seed: int) -> list[torch.Tensor]:
    """A scene with coincident pedestrians and vehicles (ties at every distance), a padded pedestrian and a
    vehicle that enters late."""
    args = list(example_inputs(b=1, n=n, m=m, s=3, k=k, seed=seed))
    args[0][0, 1:5] = args[0][0, 0]  # five pedestrians at one place: ties at the k-th distance
    args[2][0, 1] = args[2][0, 0]
    args[1][0, -1] = 0
    args[3][0, -1, :3] = 0
    return args


@pytest.mark.parametrize("name", NAMES)
def test_a_scene_within_k_is_answered_as_by_the_full_pair_twin(name):
    near, full = twins(name)
    args = example_inputs(b=2, n=6, m=3, s=4, k=near.noise_dim)
    with torch.no_grad():
        assert (near(*args) - full(*args)).abs().max() < 1e-5


@pytest.mark.parametrize("name", NAMES)
def test_a_crowd_differs_from_the_twin_and_permutations_permute_it(name):
    near, full = twins(name)
    args = crowd(30, 14, near.noise_dim, seed=3)
    g = torch.Generator().manual_seed(1)
    perm, vperm = torch.randperm(30, generator=g), torch.randperm(14, generator=g)
    permuted = [args[0][:, perm], args[1][:, perm], args[2][:, vperm], args[3][:, vperm], args[4][:, :, perm]]
    with torch.no_grad():
        out = near(*args)
        assert (out - full(*args)).abs().max() > 1e-3  # the limit bites
        assert (near(*permuted) - out[:, :, perm]).abs().max() < 1e-5


def test_nearest_keeps_every_agent_tied_with_the_kth():
    key = torch.tensor([[[4.0, 1.0, 1.0, 1.0, 9.0, interactions.FAR]]])
    idx, keep = interactions.nearest(key, 2)
    kept = sorted(idx[0, 0][keep[0, 0] > 0].tolist())
    assert kept == [1, 2, 3]  # three tied at the 2nd distance: all kept, in any input order
    idx, keep = interactions.nearest(key[..., :2], 4)  # fewer candidates than k: all real ones
    assert sorted(idx[0, 0][keep[0, 0] > 0].tolist()) == [0, 1]


@pytest.mark.parametrize("name", NAMES)
def test_metadata_is_contract_v1_2(name):
    meta = metadata(models.build(name), "none")
    assert meta["pedcast.contract"] == "1.2"
    assert meta["pedcast.neighbours"] == "8" and meta["pedcast.vehicle_neighbours"] == "8"
    assert meta["pedcast.scene_noise_dim"] == "0" and meta["pedcast.joint"] == "false"


@pytest.mark.parametrize("name", NAMES)
def test_the_exported_graph_answers_as_pytorch_on_a_crowd(name, tmp_path):
    near, _ = twins(name)
    path = tmp_path / f"{name}.onnx"
    export(near, path, "none")
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    for n, m in ((1, 1), (30, 14), (60, 3)):
        args = crowd(n, m, near.noise_dim, seed=n) if n > 5 else list(example_inputs(b=1, n=n, m=m, s=3,
                                                                                   k=near.noise_dim))
        feeds = dict(zip(INPUTS, (a.numpy() for a in args), strict=True))
        with torch.no_grad():
            np.testing.assert_allclose(sess.run(["pred"], feeds)[0], near(*args).numpy(), atol=1e-4)


@pytest.mark.parametrize("name", NAMES)
def test_the_inference_form_keeps_the_neighbour_counts(name):
    from pedcast_train.models.fast import fast_form
    model = models.build(name)
    assert metadata(fast_form(model), "none") == metadata(model, "none")
