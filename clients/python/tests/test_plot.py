"""pedcast_client.plot: a real forecast of the test server (modes, Gaussians and conflicts asked for) drawn with the
Agg backend into a PNG that must not be blank; and the package imports without matplotlib (the `[plot]` extra).

The README's picture (clients/python/plot.png) is this test's: `PEDCAST_PLOT_PNG=clients/python/plot.png` beside
the variables of conftest.py writes it there too.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import Any

import numpy as np
import pytest
from conftest import ROOT

KEEP = {"ped-1", "ped-2", "ped-3", "ped-5", "ped-8", "ped-11", "veh-0", "veh-3", "veh-4"}


def scene() -> dict[str, Any]:
    """examples/typical.json, six of its pedestrians and three of its vehicles, and the plan of a vehicle not
    observed (a planner's) driving through them at 8 m/s: a scene with a conflict."""
    with open(os.path.join(ROOT, "examples/typical.json")) as f:
        s = json.load(f)
    s["frames"] = [dict(fr, agents=[a for a in fr["agents"] if a["id"] in KEEP]) for fr in s["frames"]]
    s["plans"] = [{"id": "planner", "path": [[-20 + 3.2 * (k + 1), -3.8] for k in range(12)]}]
    return s


@pytest.fixture
def agg() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    yield plt
    plt.close("all")


def test_plot_draws_a_forecast_into_a_png_that_is_not_blank(client: Any, agg: Any, tmp_path: Any) -> None:
    from matplotlib.patches import Ellipse

    from pedcast_client import plot

    s = scene()
    f = client.predict(s, model="si-pvi-conv-vel-latent", seed=7, output={"modes": 3, "gaussian": True, "conflicts": {}})
    assert f.modes is not None and f.gaussians is not None
    firsts = [(p.id, c.vehicle) for p in f.raw.pedestrians for c in p.conflicts if c.HasField("first_step")]
    assert ("ped-5", "planner") in firsts, firsts

    ax = plot(s, f)
    fig = ax.figure
    n, samples = f.samples.shape[:2]
    assert sum(isinstance(p, Ellipse) for p in ax.patches) == n * 12  # a 90% ellipse per pedestrian and step
    assert len(ax.get_lines()) >= n * (samples + 2)  # samples, mean and observed track per pedestrian
    assert any(line.get_label() == "first conflict step" for line in ax.get_lines())
    out = tmp_path / "plot.png"
    fig.savefig(out, dpi=72)
    if os.environ.get("PEDCAST_PLOT_PNG"):
        fig.savefig(os.environ["PEDCAST_PLOT_PNG"], dpi=72, bbox_inches="tight")

    from PIL import Image

    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape[0] > 400 and img.shape[1] > 400, img.shape
    not_white = (img < 245).any(axis=2).mean()
    colours = len(np.unique(img.reshape(-1, 3), axis=0))
    assert not_white > 0.05, f"{not_white:.3f} of the pixels are not white: blank"
    assert colours > 200, f"{colours} distinct colours: not the tracks, samples, modes and ellipses"
    red = ((img[..., 0] > 200) & (img[..., 1] < 60) & (img[..., 2] < 60)).sum()
    assert red > 20, "no red conflict marker"


def test_plot_on_given_axes_with_parts_left_out(client: Any, agg: Any) -> None:
    from matplotlib.patches import Ellipse

    from pedcast_client import plot

    s = scene()
    f = client.predict(s, model="linear", seed=3, num_samples=4)
    fig, ax = agg.subplots()
    assert plot(s, f, ax, samples=False, legend=False, title="linear") is ax
    assert ax.get_title() == "linear" and not any(isinstance(p, Ellipse) for p in ax.patches) and ax.get_legend() is None
    assert len(ax.get_lines()) < len(f.ids) * 6


def test_the_package_imports_without_matplotlib() -> None:
    """matplotlib is an extra: `import pedcast_client` must not need it, and plot says how to get it."""
    code = """
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == "matplotlib":
            raise ImportError("no matplotlib here")
sys.meta_path.insert(0, Block())
import pedcast_client
assert "matplotlib" not in sys.modules
try:
    pedcast_client.plot({"frames": []}, None)
except ImportError as e:
    print(e)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd="/")
    assert out.returncode == 0, out.stderr
    assert 'pip install "pedcast-client[plot]"' in out.stdout, out.stdout
