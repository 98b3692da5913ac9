"""The example of clients/python/README.md ("Example"), run as written (only the address changed) against the test
server: its output must be the one the README shows."""

from __future__ import annotations

import os
import subprocess
import sys

from conftest import ROOT


def section(text: str, title: str) -> str:
    start = text.index(f"\n## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start:end]


def test_the_readme_example_prints_what_the_readme_says(target: str) -> None:
    with open(os.path.join(ROOT, "clients/python/README.md")) as f:
        sec = section(f.read(), "Example")
    code = sec.split("```python\n", 1)[1].split("```", 1)[0]
    shown = sec.split("```text\n", 1)[1].split("```", 1)[0]
    assert "localhost:50051" in code
    out = subprocess.run([sys.executable, "-c", code.replace("localhost:50051", target)], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout == shown
