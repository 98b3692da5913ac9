"""The ellipses' scales (pedcast_train.ellipse_scales): the squared distances as the service's Gaussians make them,
scales that make 90% of the fitted positions fall inside, and the shipped files carrying what was fitted."""

import json
from pathlib import Path

import numpy as np
import onnx
import pytest

from pedcast_train import ellipse_scales as es
from pedcast_train.metrics import gaussian_d2

MODELS = Path(__file__).resolve().parents[2] / "models"


def test_the_squared_distance_is_the_truths_under_the_samples_mean_and_unbiased_covariance() -> None:
    rng = np.random.default_rng(0)
    samples = rng.normal(size=(1, 20, 2, 12, 2))
    truth = rng.normal(size=(1, 2, 12, 2))
    d2 = gaussian_d2(samples, truth)
    at = samples[0, :, 1, 5]
    cov = np.cov(at.T)  # over S − 1
    diff = truth[0, 1, 5] - at.mean(0)
    assert d2[0, 1, 5] == pytest.approx(diff @ np.linalg.inv(cov) @ diff)
    # one sample (a deterministic model): inside only at its mean
    one = gaussian_d2(samples[:, :1], np.concatenate([samples[:, 0, :1], truth[:, 1:]], 1))
    assert one[0, 0, 0] == 0 and np.isinf(one[0, 1, 0])


def test_scaled_by_its_fit_90_percent_of_the_fitted_positions_are_inside() -> None:
    rng = np.random.default_rng(1)
    d2 = rng.chisquare(2, size=(5000, 12)) * np.linspace(1, 4, 12)  # ever more over-confident with the horizon
    scales = np.array(es.scales(d2))
    assert np.all(np.diff(scales) > 0)
    inside = (d2 / scales <= es.CHI2_2_90).mean(0)
    assert np.all(np.abs(inside - 0.9) < 0.002)


def test_every_shipped_stochastic_file_carries_its_fit() -> None:
    fitted = es.load()
    assert "si-pvi-conv-vel-latent" in fitted
    for path in sorted(MODELS.glob("*.onnx")):
        meta = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
        if meta.get("pedcast.stochastic") != "true":
            assert es.KEY not in meta, path.name
            continue
        assert json.loads(meta[es.KEY]) == fitted[path.stem], f"{path.name}: run ellipse_scales --write after --fit"
        assert len(fitted[path.stem]) == 12 and min(fitted[path.stem]) > 0
