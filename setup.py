"""Package discovery that pyproject.toml cannot express: every package under ``sim/`` and
``localization/`` found by setuptools (so a new subpackage ships without an edit here), plus
``sim.assets`` and its folders, the data mapped from the top-level ``assets/`` folder."""
from setuptools import find_namespace_packages, find_packages, setup

code = find_packages(include=["sim", "sim.*", "localization", "localization.*"])
data = ["sim.assets"] + [f"sim.assets.{p}" for p in find_namespace_packages(where="assets")]
setup(packages=code + data)
