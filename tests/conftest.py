"""Shared fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest
from toydata import make_toy_dataset


@pytest.fixture(scope="session")
def toy_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4-segment, 16 x 16, 8-frame-window dataset shared by the training tests."""
    return make_toy_dataset(tmp_path_factory.mktemp("toy_dataset"))
