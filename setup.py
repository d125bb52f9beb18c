"""Package discovery (the metadata is in pyproject.toml).

The tree's top folders ``study/``, ``fmu/`` and ``cli/`` install as ``pm3rrr.study``, ``pm3rrr.fmu``
and ``pm3rrr.cli``; every package below them is found, so a new subpackage is in the wheel without
a list to keep in sync (tests/test_packaging.py builds the wheel and checks every module is in it).
"""

from setuptools import find_packages, setup

TOP_LEVEL = ("study", "fmu", "cli")
FOUND = find_packages(include=[f"{top}{sub}" for top in TOP_LEVEL for sub in ("", ".*")])

setup(packages=[f"pm3rrr.{name}" for name in FOUND], package_dir={f"pm3rrr.{top}": top for top in TOP_LEVEL})
