"""Every script answers --help (and says what it does) without rendering anything."""
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPTS = sorted((Path(__file__).resolve().parents[1] / "scripts").glob("*.py"))


def test_all_scripts_found():
    assert {p.name for p in SCRIPTS} >= {"reproduce_paper.py", "make_video.py", "benchmark.py",
                                         "make_picture.py"}


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_help(script):
    r = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage:") and len(r.stdout.splitlines()) > 3
