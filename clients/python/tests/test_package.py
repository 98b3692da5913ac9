"""What .venv-client holds is the package as users get it (make venv-client): the wheel that `python -m build` made
from the sdist, installed alone into an empty environment, not this source tree; with the generated stubs and
py.typed; and the sdist beside it holds the same sources as the wheel, and every file of clients/python/src."""

from __future__ import annotations

import base64
import hashlib
import importlib.metadata
import json
import os
import sys
import tarfile
import urllib.parse
import urllib.request

from conftest import ROOT

SRC = os.path.join(ROOT, "clients", "python", "src")
REBUILD = "the environment is stale or made another way: run `make venv-client`"
# What the package must ship besides its modules: the committed stubs and the PEP 561 marker.
SHIPPED = ["pedcast_client/py.typed", "pedcast_client/proto/__init__.py", "pedcast_client/proto/predictor_pb2.py",
           "pedcast_client/proto/predictor_pb2.pyi", "pedcast_client/proto/predictor_pb2_grpc.py", "pedcast_client/_plot.py"]


def dist() -> importlib.metadata.Distribution:
    return importlib.metadata.distribution("pedcast-client")


def wheel_path() -> str:
    """The wheel pip installed from, as its direct_url.json (PEP 610) records it."""
    raw = dist().read_text("direct_url.json")
    assert raw, f"pedcast-client was not installed from a file (no direct_url.json): {REBUILD}"
    url = json.loads(raw)["url"]
    assert url.startswith("file:") and url.endswith(".whl"), f"installed from {url}, not a wheel: {REBUILD}"
    return urllib.request.url2pathname(urllib.parse.urlparse(url).path)


def installed() -> dict[str, bytes]:
    """The package's files as installed (RECORD), relative to site-packages, without bytecode."""
    d = dist()
    out = {}
    for f in d.files or []:
        name = str(f).replace(os.sep, "/")
        if name.startswith("pedcast_client/") and "__pycache__" not in name:
            out[name] = f.locate().read_bytes()  # type: ignore[union-attr]
    return out


def test_the_installed_package_is_the_wheel_not_the_source_tree() -> None:
    import pedcast_client

    here = os.path.realpath(pedcast_client.__file__)
    site = os.path.realpath(os.path.join(sys.prefix, "lib"))
    assert here.startswith(site) and f"{os.sep}site-packages{os.sep}" in here, here
    assert not here.startswith(os.path.realpath(SRC)), f"pedcast_client comes from the source tree: {here}"
    assert not any(os.path.realpath(p or os.getcwd()) == os.path.realpath(SRC) for p in sys.path), sys.path
    assert dist().read_text("INSTALLER").strip() == "pip"
    whl = wheel_path()
    assert os.path.isfile(whl), f"{whl} (the wheel installed) is gone: {REBUILD}"
    assert os.path.basename(whl) == f"pedcast_client-{pedcast_client.__version__}-py3-none-any.whl"


def test_the_wheel_ships_the_stubs_and_py_typed_and_declares_the_plot_extra() -> None:
    files = installed()
    missing = [f for f in SHIPPED if f not in files]
    assert not missing, f"not in the installed wheel: {missing}"
    assert files["pedcast_client/proto/predictor_pb2.pyi"].count(b"class PredictRequest") == 1
    meta = dist().metadata
    assert "plot" in (meta.get_all("Provides-Extra") or [])
    requires = dist().requires or []
    assert any(r.startswith("matplotlib") and 'extra == "plot"' in r for r in requires), requires
    assert not any(r.startswith("matplotlib") and "extra" not in r for r in requires), "matplotlib must stay optional"
    # RECORD's hashes hold for what is on disk: nothing was changed after the install
    for f in dist().files or []:
        if f.hash is not None and str(f).startswith("pedcast_client/"):
            digest = hashlib.new(f.hash.mode, f.locate().read_bytes()).digest()  # type: ignore[union-attr]
            assert base64.urlsafe_b64encode(digest).rstrip(b"=").decode() == f.hash.value, f


def test_the_sdist_holds_the_same_sources_as_the_wheel_and_the_tree() -> None:
    whl = wheel_path()
    version = dist().version
    sdist = os.path.join(os.path.dirname(whl), f"pedcast_client-{version}.tar.gz")
    assert os.path.isfile(sdist), f"no sdist beside the wheel ({sdist}): {REBUILD}"
    prefix = f"pedcast_client-{version}/src/"
    with tarfile.open(sdist) as tar:
        members = {m.name[len(prefix):]: m for m in tar.getmembers() if m.isfile() and m.name.startswith(prefix + "pedcast_client/")}
        in_sdist = {name: tar.extractfile(m).read() for name, m in members.items()}  # type: ignore[union-attr]
        names = tar.getnames()
    assert f"pedcast_client-{version}/pyproject.toml" in names and f"pedcast_client-{version}/README.md" in names
    files = installed()
    assert sorted(in_sdist) == sorted(files), "the sdist and the wheel hold different files"
    differ = [n for n in files if in_sdist[n] != files[n]]
    assert not differ, f"the sdist and the wheel differ in {differ}"
    # every file of the source package is packaged (a module or data file setuptools' rules would drop fails here);
    # their bytes are not compared with the tree's, which may be edited since the build (make test builds again)
    tree = []
    for d, dirs, fs in os.walk(os.path.join(SRC, "pedcast_client")):
        dirs[:] = [x for x in dirs if x != "__pycache__"]
        tree += [os.path.relpath(os.path.join(d, f), SRC).replace(os.sep, "/") for f in fs if not f.endswith(".pyc")]
    assert sorted(tree) == sorted(in_sdist), f"clients/python/src and the sdist hold different files: {REBUILD}"
