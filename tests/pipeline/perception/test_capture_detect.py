"""pipeline.perception.capture_detect: one frame picked out of a capture keeps its index in the stored estimate,
a batch task from the bundle's bytes gives what the decoded capture gives, and bad input is a result with the
reason, not an exception out of a worker."""

from __future__ import annotations

import pytest

from pipeline.io.capture import capture_to_bytes
from pipeline.perception.capture_detect import (CaptureTask, capture_task_on_worker, detect_in_capture,
                                                run_capture_task)
from pipeline.perception.config import DetectConfig
from pipeline.sim import SimConfig, simulate


@pytest.fixture(scope="module")
def sample():
    return simulate(5, SimConfig(image_width=320, image_height=180), n_frames=2)


def without_timing(est: dict) -> dict:
    return {k: v for k, v in est.items() if k != "timing_ms"}


def test_one_frame_keeps_its_index_into_the_capture_and_its_cluster(sample):
    one = detect_in_capture(sample.capture, sample.prior, None, DetectConfig(), frame_index=1)
    assert one.estimate.found, one.estimate.reason
    assert one.estimate.frame_index == 0 and one.estimate_json["frame_index"] == 1  # the slice's 0 is frame 1
    alone = detect_in_capture(sample.capture.frame(1), sample.prior, None, DetectConfig())
    assert without_timing(alone.estimate_json) == {**without_timing(one.estimate_json), "frame_index": 0}
    assert one.cluster_points_W.shape == (len(one.estimate.cluster_uv), 3)
    with pytest.raises(ValueError, match="^frame_index: the capture has 2 frame"):
        detect_in_capture(sample.capture, sample.prior, None, DetectConfig(), frame_index=2)


def test_a_task_from_the_bundles_bytes_gives_what_the_capture_gives(sample):
    data = capture_to_bytes(sample.capture, compressed=True)
    task = CaptureTask(7, data, sample.prior, "prior", DetectConfig(method="paper"))
    on_worker = capture_task_on_worker(task)
    direct = detect_in_capture(sample.capture, sample.prior, None, DetectConfig(method="paper"))
    assert on_worker.capture_id == 7 and on_worker.error == ""
    assert without_timing(on_worker.detection.estimate_json) == without_timing(direct.estimate_json)

    broken = run_capture_task(CaptureTask(8, data[: len(data) // 2], sample.prior, "prior", DetectConfig()), None)
    assert broken.capture_id == 8 and broken.detection is None and broken.error.startswith("capture")
    no_door = run_capture_task(CaptureTask(9, data, None, "prior", DetectConfig()), None)
    assert no_door.detection is None and no_door.error.startswith("detector:")
    with pytest.raises(ValueError, match="^detector: unknown detector"):
        capture_task_on_worker(CaptureTask(10, data, sample.prior, "yolo", DetectConfig()))
