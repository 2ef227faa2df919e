"""Shared fixtures. Data under ../shared/ is optional: a user's clone has none, so tests skip."""

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
YUD_DIR = REPO_ROOT.parent / "shared" / "data" / "yud-train"


@pytest.fixture(scope="session")
def yud_dir() -> Path:
    """The York Urban training images beside the repository, or a skip when they are absent."""
    if not (YUD_DIR / "ground_truth.json").is_file():
        pytest.skip("York Urban data not found at ../shared/data/yud-train (only present on the "
                    "project's own machines); skipping real-image tests")
    return YUD_DIR
