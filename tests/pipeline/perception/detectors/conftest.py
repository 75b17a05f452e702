"""One torch thread: on a shared, loaded CPU extra OpenMP threads only spin and slow tests down.
The DoorDetect folder as a fixture: required in CI, skipped with the reason elsewhere."""

import os
from pathlib import Path

import pytest
import torch

from pipeline.perception.detectors.dataset import resolve_data_dir

torch.set_num_threads(1)

DATA = resolve_data_dir(None)


@pytest.fixture(scope="module")
def doordetect() -> Path:
    """The DoorDetect photos. CI has them (../shared/data/doordetect, DOORKIT_DATA set by .ci/run): under
    CI=true or DOORKIT_REQUIRE_DATA=1 (.ci/run) a missing folder fails the test; elsewhere it is skipped
    with the reason (and .ci/run's skip check would still catch it)."""
    if not (DATA / "images").is_dir():
        message = f"DoorDetect data not found at {DATA} (set DOORKIT_DATA to the folder with images/ and labels/)"
        if any(os.environ.get(k, "").lower() in ("1", "true", "yes") for k in ("CI", "DOORKIT_REQUIRE_DATA")):
            pytest.fail(message + "; CI must have it", pytrace=False)
        pytest.skip(message)
    return DATA
