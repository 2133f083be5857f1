"""Shared fixtures: the real BROAD data (skipped with a reason when absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# The native library (esekf.native) is off unless a test turns it on with a folder of its own:
# the suite runs numba's code as before and never writes into the user's cache folder.
os.environ["ESEKF_NATIVE"] = "0"
os.environ.pop("ESEKF_NATIVE_DIR", None)

BROAD_DIR = Path(
    os.environ.get("ESEKF_BROAD_DIR", Path(__file__).resolve().parents[2] / "shared/data/broad/data_mat")
)


@pytest.fixture(scope="session")
def broad_dir() -> Path:
    if not BROAD_DIR.is_dir() or not any(BROAD_DIR.glob("*.mat")):
        pytest.skip(f"BROAD data not found at {BROAD_DIR} (set ESEKF_BROAD_DIR)")
    return BROAD_DIR


@pytest.fixture(scope="session")
def broad_trial(broad_dir):
    """A 60 s slice of a real trial: rest, then motion, with ground truth."""
    from esekf.readers import read_log

    log = read_log(broad_dir / "01_undisturbed_slow_rotation_A.mat")
    start = int(20 * log.rate_hz)
    return log.slice(start, start + int(60 * log.rate_hz))


# Property tests draw the same examples on every run (CI must not depend on the draw);
# HYPOTHESIS_PROFILE=explore draws new ones for a local search.
from hypothesis import settings  # noqa: E402

settings.register_profile("repeatable", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=2000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))
