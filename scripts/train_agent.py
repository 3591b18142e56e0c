#!/usr/bin/env python
"""``stereo-soccer train`` from a checkout.

The code is :mod:`sim.cli.train`; ``--help`` is its manual.
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout too
from sim.cli.train import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(prog="train_agent.py"))
