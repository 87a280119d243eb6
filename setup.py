"""Packaging beyond ``pyproject.toml``: the wheel ships the files the commands read from the top of the
repository, so that an installed gcmvs works from any folder (``gcmvs.config`` finds them).

``conf/`` (where users edit the configs) becomes ``gcmvs/conf`` and ``experiments/paper_tables.yaml`` becomes
``gcmvs/experiments/paper/paper_tables.yaml``; an editable install or ``PYTHONPATH=src`` reads the originals.
Every config folder is listed as a (data) package, so that setuptools copies its files.
"""

from setuptools import find_namespace_packages, find_packages, setup

CONF = ["gcmvs.conf", *(f"gcmvs.conf.{name}" for name in find_namespace_packages("conf"))]

setup(
    packages=[*find_packages("src"), *CONF, "gcmvs.experiments.paper"],
    package_dir={"": "src", "gcmvs.conf": "conf", "gcmvs.experiments.paper": "experiments"},
    package_data={**{name: ["*.yaml"] for name in CONF}, "gcmvs.experiments.paper": ["paper_tables.yaml"]},
)
