"""The root package's dependencies (everything else is in pyproject.toml): lef-runtime from runtime/ of this
checkout, then what the simulator, the tools and their pictures use."""

from pathlib import Path

from setuptools import setup

RUNTIME = (Path(__file__).resolve().parent / "runtime").as_uri()

setup(install_requires=[
    f"lef-runtime @ {RUNTIME}",
    "numpy>=1.24",
    "scipy>=1.10",
    "tqdm>=4.60",
    "matplotlib>=3.7",
])
