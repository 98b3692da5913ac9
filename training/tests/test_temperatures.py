"""The modes' calibration in a contract file's metadata (pedcast_train.temperatures)."""

import onnx
from onnx import TensorProto, helper

from pedcast_train import temperatures


def tiny_model() -> onnx.ModelProto:
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])
    graph = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "g", [x], [y])
    model = helper.make_model(graph)
    model.metadata_props.add(key="pedcast.model", value="m")
    model.metadata_props.add(key=temperatures.KEY, value="3")
    return model


def test_set_temperature_replaces_the_key_and_keeps_the_others() -> None:
    model = tiny_model()
    temperatures.set_temperature(model, 0.85)
    meta = [(p.key, p.value) for p in model.metadata_props]
    assert meta == [("pedcast.model", "m"), (temperatures.KEY, "0.85")]


def test_set_calibration_writes_both_keys() -> None:
    model = tiny_model()
    temperatures.set_calibration(model, {"temperature": 1.2, "distance_weight": -0.25})
    meta = [(p.key, p.value) for p in model.metadata_props]
    assert meta == [("pedcast.model", "m"), (temperatures.KEY, "1.2"), (temperatures.DISTANCE_KEY, "-0.25")]


def test_the_fitted_calibrations_are_in_range_and_name_shipped_models() -> None:
    fitted = temperatures.load()
    assert fitted, "mode_calibration.json is missing"
    assert all(c["temperature"] > 0 and abs(c["distance_weight"]) <= 10 for c in fitted.values())
    assert "si-pvi-conv-vel-latent" in fitted


def test_the_batching_entries_of_a_recalibrated_file_move_to_its_new_version(tmp_path) -> None:
    import json

    batching = tmp_path / "batching.json"
    def table(v: str) -> dict:
        return {"cpu": "c", "models": {"m": {"version": v, "exact": True}, "other": {"version": "aaa", "exact": True}}}

    batching.write_text(json.dumps({"tables": [table("old"), table("older")]}))
    assert temperatures.carry_batching_entries(batching, "m", "old", "new") == 1
    tables = json.loads(batching.read_text())["tables"]
    # only the entry measured on the old file moves; another table's, of yet another file, stays as it was
    assert [t["models"]["m"]["version"] for t in tables] == ["new", "older"]
    assert [t["models"]["other"]["version"] for t in tables] == ["aaa", "aaa"]
    assert temperatures.carry_batching_entries(tmp_path / "none.json", "m", "old", "new") == 0


def test_the_version_is_the_services() -> None:
    # src/engine/onnx.rs version_of: the first 6 bytes of the sha256, in hex
    assert temperatures.version_of(b"") == "e3b0c44298fc"


def test_plan_modes_log_loss_is_the_closest_modes_and_the_fit_harms_no_clip() -> None:
    import numpy as np

    from pedcast_train import plan_modes

    # two pedestrians: modes of shares 0.75 / 0.25 (the second 3 m off), the closest the first, then the second
    logs = np.log(np.array([[0.75, 0.25, 0, 0, 0, 0], [0.75, 0.25, 0, 0, 0, 0]]) + 1e-300)
    logs[:, 2:] = -np.inf
    dists = np.array([[0.0, np.log1p(3.0), 0, 0, 0, 0]] * 2)
    losses = plan_modes.log_losses(logs, dists, np.array([0, 1]))
    assert abs(losses[(1.0, 0.0)] - -(np.log(0.75) + np.log(0.25)) / 2) < 1e-9
    # a clip that any calibration makes worse keeps the raw shares
    worse = {g: v + (0.0 if g == (1.0, 0.0) else 1.0) for g, v in losses.items()}
    assert plan_modes.robust_fit({"a": 2, "b": 2}, {"a": losses, "b": worse}) == (1.0, 0.0)
