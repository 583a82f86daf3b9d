"""Shared fixtures."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

TINY_STUDY = {
    "name": "tiny",
    "base": {"dimension": 2, "shots": 5},
    "factors": {
        "d": {"path": "shot.diameter_mm", "levels": [0.5, 1.18, 2.0]},
        "H": {"path": "nozzle.standoff_mm", "levels": [60, 120, 180]},
    },
    "design": {"type": "full_factorial"},
    "replicates": 2,
    "seed": 7,
}


@pytest.fixture
def tiny_study() -> dict:
    """A 9-point, 2-replicate study mapping (18 runs), a fresh copy for each test."""
    return copy.deepcopy(TINY_STUDY)


@pytest.fixture
def write_study(tmp_path):
    """Write a study mapping as ``<tmp>/<name>.yaml`` under a ``study:`` key; its path."""

    def write(spec: dict, name: str | None = None) -> Path:
        path = tmp_path / f"{name or spec.get('name', 'study')}.yaml"
        path.write_text(yaml.safe_dump({"study": spec}, sort_keys=False))
        return path

    return write
