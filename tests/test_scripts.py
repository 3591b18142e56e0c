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


@pytest.mark.parametrize("jitter, message", [("0.1,0.1", "DX,DY,DTHETA"),
                                             ("0.3,0.3,0", "of a landmark")])
def test_seed_study_refuses_a_bad_trial_jitter_before_rendering(tmp_path, jitter, message):
    """A malformed jitter, or one that moves a trial onto a landmark, is a usage error with
    the reason (exit 2, nothing written), not a failure minutes into the run."""
    script = SCRIPTS[0].parent / "seed_study.py"
    out = tmp_path / "s.md"
    r = subprocess.run([sys.executable, str(script), "--out", str(out), "--seeds", "0",
                        "--trial-jitter", jitter], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert not out.exists()


def test_seed_study_rebuilds_the_committed_page_from_its_saved_numbers(tmp_path):
    """--from-json writes the page of a saved study without rendering: the committed
    docs/seed_study_moved.json gives the committed page back; a file that is not a saved
    study is a usage error."""
    script = SCRIPTS[0].parent / "seed_study.py"
    docs = script.parents[1] / "docs"
    out = tmp_path / "s.md"
    r = subprocess.run([sys.executable, str(script), "--out", str(out), "--from-json",
                        str(docs / "seed_study_moved.json")], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert out.read_text() == (docs / "seed_study_moved.md").read_text()
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    r = subprocess.run([sys.executable, str(script), "--out", str(out), "--from-json",
                        str(bad)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "not a saved seed study" in r.stderr, r.stderr


def test_command_dispatches_and_refuses_unknown_subcommands(capsys):
    """stereo-soccer SUBCOMMAND runs that module's main with its own prog name; an unknown
    subcommand is a usage error listing the valid ones; no subcommand prints the list."""
    from sim.cli import COMMANDS, main

    with pytest.raises(SystemExit) as exc:
        main(["no-such-job"])
    assert exc.value.code == 2 and "reproduce" in capsys.readouterr().err
    assert main([]) == 2 and "subcommands:" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        main(["sweep", "--help"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.startswith("usage: stereo-soccer sweep")
    # Every script in scripts/ wraps a registered subcommand's module.
    modules = {m for m, _ in COMMANDS.values()}
    for script in SCRIPTS:
        text = script.read_text()
        assert any(f"from sim.cli.{m} import main" in text for m in modules), script.name
