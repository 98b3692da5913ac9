"""The committed stubs are what proto/ gives: a proto change without `generate_stubs.py` fails here (make test)."""

from __future__ import annotations

import importlib.util
import os

HERE = os.path.dirname(os.path.abspath(__file__))


def test_committed_stubs_match_the_proto() -> None:
    spec = importlib.util.spec_from_file_location("generate_stubs", os.path.join(HERE, "..", "generate_stubs.py"))
    assert spec is not None and spec.loader is not None
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    problems = gen.check()
    assert not problems, ("the committed stubs are stale: run `.venv-client/bin/python clients/python/generate_stubs.py` "
                          "and commit them\n" + "\n".join(problems))


def test_the_installed_package_is_the_one_tested() -> None:
    """`pip install ./clients/python` (not editable, not this folder on sys.path): what users get."""
    import pedcast_client

    assert "site-packages" in pedcast_client.__file__, pedcast_client.__file__
