"""The model registry and the shared training loss."""
import pytest
import torch

from pedcast_train import contract, data, models
from pedcast_train.geometry import Gaussian2d, masked_nll


def test_registry_lists_every_shipped_name_once_in_order():
    assert models.names() == ["linear", "conv", "social-stgcnn", "social-iwstcnn", "pvi-conv", "si-pvi-conv",
                              "pvi-conv-vel", "si-pvi-conv-vel", "si-conv-vel", "si-pvi-conv-vel-corr",
                              "si-pvi-conv-vel-latent", "si-conv-vel-latent", "si-pvi-conv-vel-world",
                              "si-pvi-conv-vel-joint", "lstm", "si-lstm", "si-pvi-lstm",
                              "si-lstm-vel", "si-pvi-lstm-vel", "social-lstm", "social-gan",
                              "si-pvi-conv-vel-latent-k8", "si-pvi-lstm-vel-k8", "si-pvi-conv-vel-latent-plan"]
    for name in models.names():
        model = models.build(name)
        assert model.name == name
        rebuilt = models.rebuild(type(model).__name__, model.config())
        assert rebuilt.config() == model.config()


def test_unknown_model_names_the_known_ones():
    with pytest.raises(ValueError, match="known: linear, conv"):
        models.build("nope")


def test_data_uses_the_contract_constants():
    assert (data.OBS_LEN, data.PRED_LEN, data.DT) == (contract.OBS_LEN, contract.PRED_LEN, contract.DT) == (8, 12, 0.4)
    assert contract.SEQ_LEN == 20


def test_masked_nll_averages_steps_then_real_pedestrians():
    g = Gaussian2d(torch.randn(2, 3, 12, 5))
    target = torch.randn(2, 3, 12, 2)
    mask = torch.tensor([[1.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    per_ped = g.nll(target).mean(-1)
    expected = (per_ped[0, 0] + per_ped[0, 1] + per_ped[1, 0]) / 3
    assert torch.allclose(masked_nll(g, target, mask), expected)
    # padded rows do not matter, whatever they hold
    target2 = target.clone()
    target2[0, 2] = 1e3
    assert torch.allclose(masked_nll(g, target2, mask), expected)


def test_report_marks_comparisons_that_are_not_like_for_like():
    from pathlib import Path

    from pedcast_train.report import _change

    fit = {"data": "dut", "train_part": "fit", "select_part": "select"}
    train = {"data": "dut"}  # a record from before the selection split: trained on train, chosen on val
    results = {"a": (Path("a.onnx"), {"ade": 0.9, "fde": 1.8}, fit),
               "b": (Path("b.onnx"), {"ade": 1.0, "fde": 2.0}, fit),
               "c": (Path("c.onnx"), {"ade": 1.0, "fde": 2.0}, train)}
    assert _change(results, "a", ["b"]) == "-10.00% ADE, -10.00% FDE against `b`"
    assert _change(results, "a", ["c"]).endswith(
        "(not like for like: trained on dut fit, chosen on select vs dut train, chosen on val)")
