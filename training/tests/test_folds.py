"""The folds of the budgeted selection protocol (data.DUT_FOLDS) and the rule that reads them (folds.py)."""
import json

from pedcast_train import data, folds


def dut_files(tmp_path):
    """A data root with empty DUT clip files of the real names: the tests run without ../shared/data."""
    root = tmp_path / "data"
    (root / "dut").mkdir(parents=True, exist_ok=True)
    names = [f"intersection_{i:02d}" for i in range(1, 12)] + [f"roundabout_{i:02d}" for i in range(1, 6)]
    for name in names:
        (root / "dut" / f"{name}.txt").write_text("")
    return root


def test_folds_split_the_training_clips_by_kind_and_never_touch_val(tmp_path):
    root = dut_files(tmp_path)
    held = [set(f.stem for f in data.dut_clips(f"fold{k}", root)) for k in range(data.DUT_FOLDS)]
    train = {f.stem for f in data.dut_clips("train", root)}
    assert set().union(*held) == train and sum(map(len, held)) == len(train)  # a partition of the training clips
    assert all(any(c.startswith("roundabout") for c in h) for h in held)  # each fold holds both kinds
    for k in range(data.DUT_FOLDS):
        assert {f.stem for f in data.dut_clips(f"fold{k}-rest", root)} == train - held[k]
    assert not train & set(data.DUT_VAL_CLIPS)


def test_the_rule_adopts_added_data_only_on_most_folds_and_the_mean(tmp_path):
    def record(name, k, ade):
        history = [{"epoch": e, "val_ade": ade + (19 - e) * 0.01, "val_fde": 2 * ade} for e in range(20)]
        (tmp_path / f"{name}-fold{k}.run.json").write_text(json.dumps(
            {"epochs": 20, "wall_minutes": 10.0, "history": history}))

    for k, (alone, more) in enumerate([(0.30, 0.29), (0.30, 0.29), (0.30, 0.31), (0.30, 0.29)]):
        record("m", k, alone)
        if k < 3:
            record("m+dut+eth-ucy", k, more)
    # fold 3 has no run with the added data yet: 3 may still win
    assert folds.table(tmp_path, "m", root=dut_files(tmp_path))[1] is None
    record("m+dut+eth-ucy", 3, 0.29)
    lines, adopt = folds.table(tmp_path, "m", root=dut_files(tmp_path))
    assert adopt is True and "lower with it on 3 of 4 folds" in lines[-1]
    record("m+dut+eth-ucy", 0, 0.40)  # now lower on 2 folds only
    assert folds.table(tmp_path, "m", root=dut_files(tmp_path))[1] is False


def test_the_rule_keeps_dut_alone_once_the_added_data_cannot_win_enough_folds(tmp_path):
    def record(name, k, ade):
        history = [{"epoch": 19, "val_ade": ade, "val_fde": 2 * ade}]
        (tmp_path / f"{name}-fold{k}.run.json").write_text(json.dumps({"epochs": 20, "wall_minutes": 1.0,
                                                                        "history": history}))

    for k, (alone, more) in enumerate([(0.30, 0.31), (0.30, 0.29)]):
        record("m", k, alone)
        record("m+dut+eth-ucy", k, more)
    # lost 1 of 2: folds 2 and 3 could still make 3 wins
    assert folds.table(tmp_path, "m", root=dut_files(tmp_path))[1] is None
    record("m", 2, 0.30)
    record("m+dut+eth-ucy", 2, 0.30)  # level is not lower
    lines, adopt = folds.table(tmp_path, "m", root=dut_files(tmp_path))
    assert adopt is False and "keep DUT alone" in lines[-1]
