"""Shared test fixtures. Tests are named by layer: test_models_*, test_sim_*, test_controllers_*,
test_mpc_* (the wiring), test_examples_*."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAM_PATH = Path(os.environ.get("ACRKN_PAM_DATA", ROOT.parent / "shared" / "data" / "pam" / "pam_episodes.npz"))


@pytest.fixture(scope="session")
def pam_path() -> Path:
    if not PAM_PATH.exists():
        pytest.skip(f"PAM data not found at {PAM_PATH} (set ACRKN_PAM_DATA to point at a copy)")
    return PAM_PATH


def pytest_configure(config):
    # The models' recurrences are many small ops: one thread is fastest, and on a shared 2-core
    # machine more threads oversubscribe the cores (measured: 5x slower training steps).
    import torch

    torch.set_num_threads(1)
