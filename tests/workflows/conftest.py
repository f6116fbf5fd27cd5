"""Fixtures of the workflows study tests."""

from __future__ import annotations

from pathlib import Path

import pytest
from study_helpers import TINY


@pytest.fixture
def tiny_path() -> Path:
    """The tiny tilt study of tests/workflows/data (4 cases, under a second each)."""
    return TINY
