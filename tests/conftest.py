"""Shared fixtures. Real frames come from ``../shared/data`` (or ``$ROBUSTCALIB_SHARED_DATA``) and are never
committed; tests that need them skip with a clear reason when the folder is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

torch.set_num_threads(min(2, torch.get_num_threads()))

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("ROBUSTCALIB_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of the real data folder, or skip."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} is absent (set ROBUSTCALIB_SHARED_DATA to use another)")
    return SHARED_DATA


def shared_subdir(name: str) -> Path:
    """``shared_data / name`` or skip when that set is missing."""
    path = SHARED_DATA / name
    if not path.exists():
        pytest.skip(f"real data set {path} is absent")
    return path


@pytest.fixture
def one_torch_thread():
    """Small nets on a busy 2-core machine run fastest on one torch thread (used by the model/loss/engine tests)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)
