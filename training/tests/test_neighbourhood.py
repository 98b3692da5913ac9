"""The neighbourhood variants (issue 31): the k nearest agents of each pedestrian, selected inside the graph."""
import numpy as np
import onnxruntime as ort
import pytest
import torch

from pedcast_train import interactions, models, neighbour_input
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
def test_metadata_is_contract_v1_2_or_v1_3_given_its_neighbours(name):
    model = models.build(name)
    meta = metadata(model, "none")
    given = name == "si-pvi-conv-vel-latent-k8"  # the conv family's files are given their neighbours (issue 45)
    assert model.neighbour_input == given
    assert meta["pedcast.contract"] == ("1.3" if given else "1.2")
    assert meta.get("pedcast.neighbour_input") == ("true" if given else None)
    assert meta["pedcast.neighbours"] == "8" and meta["pedcast.vehicle_neighbours"] == "8"
    assert meta["pedcast.scene_noise_dim"] == "0" and meta["pedcast.joint"] == "false"


def test_the_reference_neighbours_are_what_the_graph_chose():
    """neighbour_indices (the rule the service's grid search follows) against the in-graph `nearest` of v1.2, on
    crowds with ties at the k-th distance, a padded pedestrian and vehicles unseen at the last steps."""
    for n, m, k in ((30, 14, 8), (12, 5, 8), (40, 20, 2)):
        ped, ped_mask, veh, veh_mask, _ = crowd(n, m, 24, seed=n)
        veh_mask[0, 2, 5:] = 0  # last seen at step 4
        veh_mask[0, 3] = 0  # never seen
        given = neighbour_input.neighbour_indices(ped.numpy(), ped_mask.numpy(), veh.numpy(), veh_mask.numpy(), k, k)
        for key, (idx, keep) in (
                ("ped_neighbours", interactions.nearest(interactions.pedestrian_key(ped[:, :, -1], ped_mask), k + 1)),
                ("veh_neighbours", interactions.nearest(interactions.vehicle_key(ped[:, :, -1], veh, veh_mask), k))):
            for i in range(n):
                if ped_mask[0, i] == 0:
                    assert (given[key][0, i] == -1).all()
                    continue
                want = sorted(idx[0, i][keep[0, i] > 0].tolist())
                assert sorted(j for j in given[key][0, i].tolist() if j >= 0) == want, (key, i)


def test_indices_outside_the_scene_index_nothing(tmp_path):
    """A V2 client's stray index is no agent: -1, N and beyond give what no neighbour gives."""
    near, _ = twins("si-pvi-conv-vel-latent-k8")
    path = tmp_path / "k8.onnx"
    export(near, path, "none")
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    args = example_inputs(b=1, n=4, m=2, s=2, k=near.noise_dim)
    feeds = dict(zip(INPUTS, (a.numpy() for a in args), strict=True))
    lone = feeds | {"ped_neighbours": np.array([[[0], [1], [2], [3]]]), "veh_neighbours": np.full((1, 4, 1), -1)}
    stray = feeds | {"ped_neighbours": np.array([[[0, 4], [1, -3], [2, 99], [3, -1]]]),
                     "veh_neighbours": np.array([[[2], [-1], [7], [2]]])}
    np.testing.assert_allclose(sess.run(["pred"], stray)[0], sess.run(["pred"], lone)[0], atol=1e-6)


@pytest.mark.parametrize("name", NAMES)
def test_the_exported_graph_answers_as_pytorch_on_a_crowd(name, tmp_path):
    near, _ = twins(name)
    path = tmp_path / f"{name}.onnx"
    export(near, path, "none")
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    for n, m in ((1, 1), (30, 14), (60, 3)):
        args = crowd(n, m, near.noise_dim, seed=n) if n > 5 else list(example_inputs(b=1, n=n, m=m, s=3,
                                                                                   k=near.noise_dim))
        feeds = neighbour_input.feeds_with_neighbours(sess, dict(zip(INPUTS, (a.numpy() for a in args), strict=True)))
        with torch.no_grad():
            real = args[1][0].numpy() > 0  # a padded pedestrian's row is meaningless (and now chooses no neighbours)
            np.testing.assert_allclose(sess.run(["pred"], feeds)[0][:, :, real], near(*args).numpy()[:, :, real],
                                       atol=1e-4)


@pytest.mark.parametrize("name", NAMES)
def test_the_inference_form_keeps_the_neighbour_counts(name):
    from pedcast_train.models.fast import fast_form
    model = models.build(name)
    assert metadata(fast_form(model), "none") == metadata(model, "none")
