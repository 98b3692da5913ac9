"""The conflicts' calibration (pedcast_train.conflict_calibration): its two fits, the choice between them, and the
shipped files carrying what was fitted."""

from pathlib import Path

import numpy as np
import onnx
import pytest

from pedcast_train import conflict_calibration as cc

MODELS = Path(__file__).resolve().parents[2] / "models"


def test_isotonic_pools_the_levels_that_fall_and_never_says_0_or_1() -> None:
    # share 0: 1 in 100 conflicted; 0.5: 3 of 4; 0.55: 1 of 4 (a fall, pooled with 0.5); 1: 10 of 10
    shares = np.r_[np.zeros(100), np.full(4, 0.5), np.full(4, 0.55), np.ones(10)]
    outcomes = np.r_[np.eye(1, 100)[0], [1, 1, 1, 0], [1, 0, 0, 0], np.ones(10)]
    knots = cc.isotonic(shares, outcomes)
    assert len(knots) == len(cc.KNOTS) and np.all(np.diff(knots) >= 0)
    rate = outcomes.mean()
    assert knots[0] == pytest.approx((1 + cc.SHRINK * rate) / (100 + cc.SHRINK))
    assert knots[10] == knots[11] == pytest.approx((4 + 2 * cc.SHRINK * rate) / (8 + 2 * cc.SHRINK))
    assert 0 < knots[0] and knots[-1] < 1


def test_logistic_rises_with_the_share_and_a_falling_one_is_the_constant_rate() -> None:
    rng = np.random.default_rng(0)
    shares = rng.integers(0, 21, 4000) / 20
    outcomes = (rng.random(4000) < 0.1 + 0.6 * shares).astype(float)
    knots = cc.logistic(shares, outcomes)
    assert np.all(np.diff(knots) > 0) and knots[0] < 0.2 < 0.6 < knots[-1]
    backwards = cc.logistic(shares, (rng.random(4000) < 0.7 - 0.6 * shares).astype(float))
    assert np.ptp(backwards) == 0
    # a deterministic model's shares are 0 or 1 only: finite, and still rising
    assert np.all(np.isfinite(cc.logistic(np.r_[np.zeros(50), np.ones(50)], np.r_[np.zeros(49), 1, np.ones(50)])))


def test_the_method_is_chosen_on_held_out_runs_of_the_cases() -> None:
    rng = np.random.default_rng(1)
    shares = rng.integers(0, 21, 3000) / 20
    outcomes = (rng.random(3000) < shares**2).astype(float)
    found = cc.fit({"a": {"any": (shares, outcomes), "step": (shares, outcomes)}})
    assert found["method"] == min(cc.METHODS, key=lambda m: found["held_out_brier"][m])
    assert found["cases"] == 3000 and found["share"][0] == 0 and found["share"][-1] == 1
    assert cc.held_out_brier("isotonic", shares, outcomes) < cc.held_out_brier("isotonic", shares, 1 - outcomes) + 1


def test_every_shipped_file_carries_its_fit_from_dut_select() -> None:
    fitted = cc.load()
    assert "si-pvi-conv-vel-latent" in fitted
    for path in sorted(MODELS.glob("*.onnx")):
        meta = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
        assert path.stem in fitted, f"{path.name} has no fit: python -m pedcast_train.conflict_calibration --fit"
        assert meta.get(cc.KEY) == cc.metadata_value(fitted[path.stem]), f"{path.name}: run --write after --fit"
        c = fitted[path.stem]
        assert c["fitted_on"] == "dut select"
        for key in ("at_some_step", "per_step"):
            assert np.all(np.diff(c[key]) >= 0) and 0 <= min(c[key]) and max(c[key]) <= 1, (path.name, key)
