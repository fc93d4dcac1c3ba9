"""Where the tests find the real data sets of ../shared/data (never copied into the repo)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def shared_data_dir(name: str) -> Path:
    """The folder of data set ``name``: under $GS3LAM_DATA_DIR when set, else
    <repo>/../shared/data. Skips the calling test when it is not there."""
    base = (
        Path(os.environ["GS3LAM_DATA_DIR"])
        if os.environ.get("GS3LAM_DATA_DIR")
        else (REPO.parent / "shared" / "data")
    )
    path = base / name
    if not path.is_dir():
        pytest.skip(f"shared data set {name!r} not found at {path} (set GS3LAM_DATA_DIR)")
    return path
