"""Shared test helpers: where ``shared/`` lives and the conformance vectors.

``shared/`` sits beside the repository (CI clones the repo into another folder with a copy
of ``shared/`` next to it); the environment variable ``MSRS_SHARED`` overrides the location.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest


def shared_dir() -> Path:
    override = os.environ.get("MSRS_SHARED")
    if override:
        return Path(override).expanduser().resolve()
    return Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def conformance_vectors() -> list[dict]:
    """Every line of ``shared/conformance/pcm_vectors.jsonl``; a missing file is a failure."""
    path = shared_dir() / "conformance" / "pcm_vectors.jsonl"
    if not path.is_file():
        pytest.fail(
            f"conformance vectors not found at {path}: put shared/ beside the repository "
            "or point MSRS_SHARED at it",
            pytrace=False,
        )
    with path.open() as handle:
        return [json.loads(line) for line in handle if line.strip()]
