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
