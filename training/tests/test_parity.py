"""ONNX-vs-PyTorch parity for every model family (untrained weights: parity is about the graph)."""
import pytest
import torch

from pedcast_train import models
from pedcast_train.export import export
from pedcast_train.parity import TOLERANCE_M, check_parity


@pytest.mark.parametrize("name", models.names())
def test_export_matches_pytorch(tmp_path, name):
    torch.manual_seed(0)
    model = models.build(name)
    out = tmp_path / f"{name}.onnx"
    export(model, out, trained_on="none")
    assert check_parity(model, out) <= TOLERANCE_M


def test_parity_check_catches_a_wrong_graph(tmp_path):
    torch.manual_seed(0)
    model = models.build("conv")
    out = tmp_path / "conv.onnx"
    export(model, out, trained_on="none")
    with torch.no_grad():
        model.txp[-1].bias.add_(0.5)  # the module now differs from the exported graph
    with pytest.raises(AssertionError):
        check_parity(model, out)
