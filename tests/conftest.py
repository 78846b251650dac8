"""Shared fixtures: the real-data root (tests that need it skip with a reason when absent)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from nsp_env.paths import find_data_root

torch.set_num_threads(2)


@pytest.fixture(scope="session")
def data_root() -> Path:
    """The dataset folder (NSP_DATA or ../shared/data); skips the test when it is absent."""
    root = find_data_root()
    if root is None:
        pytest.skip(
            "real datasets not found: set NSP_DATA to the folder holding sdd/ and eth_ucy/ "
            "(README.md, 'Datasets')"
        )
    return root
