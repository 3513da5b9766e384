"""Shared pytest fixtures: a tiny synthetic BOP dataset generated once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from swifttrack.data.synthetic import SyntheticConfig, generate


@pytest.fixture(scope="session")
def tiny_config() -> SyntheticConfig:
    """The ``tiny`` synthetic preset used by every test."""
    return SyntheticConfig.tiny()


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory, tiny_config: SyntheticConfig) -> Path:
    """Root of the tiny synthetic BOP dataset (train/val/test), generated once."""
    root = tmp_path_factory.mktemp("synthetic") / "tiny"
    return generate(root, tiny_config, progress=False)
