"""The evaluator's metrics (metrics.py), on small hand-made forecasts."""
import math

import numpy as np
import torch

from pedcast_train.metrics import KDE_LOG_PDF_FLOOR, Totals, kde_log_pdf


def reference_kde_log_pdf(samples: np.ndarray, y: np.ndarray) -> float:
    """scipy.stats.gaussian_kde(samples.T).logpdf(y) written out: Scott's factor n^(-1/6), covariance
    factor^2 * np.cov (unbiased)."""
    n = len(samples)
    h = np.cov(samples.T) * n ** (-1 / 3)
    inv = np.linalg.inv(h)
    terms = [-0.5 * (y - x) @ inv @ (y - x) for x in samples]
    return float(np.log(np.mean(np.exp(terms))) - np.log(2 * np.pi) - 0.5 * np.log(np.linalg.det(h)))


def test_kde_matches_scipy_default_formula():
    rng = np.random.default_rng(0)
    samples = rng.normal(size=(20, 2)) * [0.5, 0.2] + [1.0, -2.0]
    for y in (np.array([1.1, -2.05]), np.array([1.5, -1.7]), np.array([2.0, -1.0])):
        got, degenerate = kde_log_pdf(torch.tensor(samples, dtype=torch.float32), torch.tensor(y, dtype=torch.float32))
        assert not degenerate
        ref = max(reference_kde_log_pdf(samples.astype(np.float32).astype(np.float64), y), KDE_LOG_PDF_FLOOR)
        assert math.isclose(float(got), ref, rel_tol=1e-5, abs_tol=1e-5)


def test_kde_floor_and_degenerate_samples():
    far, _ = kde_log_pdf(torch.randn(20, 2) * 0.01, torch.tensor([100.0, 0.0]))
    assert float(far) == KDE_LOG_PDF_FLOOR
    same, degenerate = kde_log_pdf(torch.ones(20, 2), torch.ones(2))
    assert bool(degenerate) and float(same) == KDE_LOG_PDF_FLOOR


def test_totals_miss_rate_proximity_and_kde():
    # 2 pedestrians, 20 samples: pedestrian 0 forecast around the truth, pedestrian 1 every sample 3 m off at the end
    fut = torch.zeros(1, 2, 12, 2)
    fut[0, :, :, 0] = torch.arange(1, 13.0) * 0.5
    noise = torch.randn(1, 20, 2, 12, 2, generator=torch.Generator().manual_seed(0))
    pred = fut[:, None].repeat(1, 20, 1, 1, 1) + noise * 0.05
    pred[:, :, 1, :, 1] += torch.linspace(0.25, 3.0, 12)
    # one vehicle, observed at the last 6 steps, 0.3 m beside pedestrian 0's truth
    veh = fut[:, :1].clone()
    veh[..., 1] -= 0.3
    vmask = torch.zeros(1, 1, 12)
    vmask[..., 6:] = 1
    t = Totals()
    t.add(pred, fut, torch.ones(1, 2), veh * vmask[..., None], vmask)
    s = t.summary()
    assert s["miss_rate"] == 0.5
    assert s["kde_degenerate_rate"] == 0.0 and s["kde_nll"] is not None
    # pedestrian 0's points lie about 0.3 m from the vehicle: within 1 m and (nearly all) within 0.5 m; pedestrian
    # 1's drift away from it; only the 6 observed steps count
    assert 0.4 < s["vehicle_proximity_rate_05"] <= s["vehicle_proximity_rate"] <= 0.75
    manual = []
    for n in range(2):
        for step in range(12):
            lp, _ = kde_log_pdf(pred[0, :, n, step], fut[0, n, step])
            manual.append(float(lp))
    assert math.isclose(s["kde_nll"], -np.mean(manual), rel_tol=1e-9)


def test_deterministic_forecasts_count_as_the_floor():
    fut = torch.zeros(1, 1, 12, 2)
    t = Totals()
    t.add(fut[:, None].repeat(1, 20, 1, 1, 1), fut, torch.ones(1, 1), torch.zeros(1, 1, 12, 2), torch.zeros(1, 1, 12))
    s = t.summary()
    assert s["kde_nll"] == -KDE_LOG_PDF_FLOOR and s["kde_degenerate_rate"] == 1.0


def test_modes_are_the_services_endpoint_nms_and_av2_scores() -> None:
    """The Python side of src/modes.rs's unit tests: two groups of samples are two modes with their shares."""
    import numpy as np

    from pedcast_train.modes import reduce_nms, score

    steps = np.arange(1, 13)[:, None] * 0.4
    east = [np.hstack([steps * (1.0 + 0.01 * i), 0 * steps]) for i in range(14)]
    north = [np.hstack([0 * steps, steps * (1.0 + 0.01 * i)]) for i in range(6)]
    trajectories, shares = reduce_nms(np.stack(east + north), 6, 1.0)
    assert shares.tolist() == [0.7, 0.3]
    assert trajectories[0][-1][0] > 4.0 and trajectories[1][-1][1] > 4.0
    truth = np.hstack([steps, 0 * steps])
    s = score(trajectories, shares, truth)
    assert s["missed"] == 0.0 and abs(s["brier_min_fde"] - (s["min_fde"] + 0.09)) < 1e-12


def test_conflicts_use_the_services_footprint_and_headings():
    import numpy as np

    from pedcast_train.metrics import headings, inside

    # A car driving +x at 2 m per step from x = 0, then stopped after step 6: the heading stays +x.
    path = np.array([[2.0 * min(k, 6), 0.0] for k in range(1, 13)])
    h = headings(np.zeros(2), path, None)
    assert np.allclose(h, [[1.0, 0.0]] * 12)
    # 1.2 m beside its centre line (inside the 0.9 + 0.5 m grown half-width) at x = 10, 2 m beside: outside
    beside, clear = np.full((12, 2), [10.0, 1.2]), np.full((12, 2), [10.0, 2.0])
    hits = inside(np.stack([beside, clear]), path, h)
    assert hits[0, 3:6].all() and not hits[0, :3].any() and not hits[1].any()
    # a vehicle that never moves points the way it was seen going, else +x
    still = np.zeros((12, 2))
    assert np.allclose(headings(np.zeros(2), still, np.array([0.0, -1.0])), [[0.0, 1.0]] * 12)
    assert np.allclose(headings(np.zeros(2), still, None), [[1.0, 0.0]] * 12)
