"""What the robot saw (pipeline.execution.trial_frames): a look's frame is a small JPEG with its
intrinsics, the box and the true handle in it; the record keeps its frames through save_record /
load_record; a record made before frames loads with none."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.execution.perceive import PerceptionConfig, camera_facing_handle, estimate_handle, render_capture
from pipeline.execution.record import FRAME_JPEG_KEY, RecordBuilder, load_record, read_frame_jpeg, save_record
from pipeline.execution.trial_frames import TrialFrameConfig, decode_jpeg, trial_frame
from pipeline.geometry.se3 import make_transform
from pipeline.planning.scenarios import COMBINATIONS, make_case
from pipeline.sim.config import SimConfig
from pipeline.sim.scene import scene_for_door


@pytest.fixture(scope="module")
def look():
    """A lever door seen from 0.6 m by the ray caster (realistic sensor), the camera believed 2 cm
    off to the side of where it is, and the prior detector's estimate."""
    case = make_case(5, next(c for c in COMBINATIONS if c == ("ccw", "+y", "lever")))
    handle = case.door.handles[0]
    config = PerceptionConfig(sim=SimConfig(sensor="d435i-realistic"))
    scene = scene_for_door(case.door, handle.face, np.random.default_rng(3), config.sim, wall_thickness_m=0.10)
    X_WH = case.door.X_WD @ handle.X_DH
    X_WC_true = camera_facing_handle(X_WH, 0.6, 0.1)
    X_WC_believed = make_transform(None, [0.02, 0.0, 0.0]) @ X_WC_true
    capture = render_capture(scene, X_WC_true, X_WC_believed, config, np.random.default_rng(1), t0_s=4.0)
    est = estimate_handle(capture, case.door, None, config)
    assert est.found, est.reason
    return capture, est, X_WH, X_WC_true


def _builder_with(frames) -> RecordBuilder:
    b = RecordBuilder()
    for k in range(3):
        b.add("observe", t_s=0.02 * k, base_xytheta=np.zeros(3), base_estimate_xytheta=np.zeros(3), q=np.zeros(7),
              q_command=np.zeros(7), leaf_angle_rad=0.0, handle_position=0.0, force_W=np.zeros(3),
              torque_W=np.zeros(3), gripper_width_m=0.08, plan_time_s=0.0, latched=1.0)
    b.frames.extend(frames)
    return b


def test_a_looks_frame_is_a_small_jpeg_with_the_box_and_the_true_handle_in_it(look):
    capture, est, X_WH, X_WC_true = look
    f = trial_frame(capture, est, stage="look", X_WC_true=X_WC_true, X_WH_true=X_WH, X_WH_true_believed=X_WH)
    assert (f.width, f.height) == (320, 180) and f.frame_index == est.frame_index
    assert f.t_s == pytest.approx(capture.timestamp[f.frame_index])
    rgb = decode_jpeg(f.jpeg)
    assert rgb.shape == (180, 320, 3) and len(f.jpeg) < 20_000
    # the JPEG is the capture's frame, downscaled (a blurred comparison: JPEG and resampling errors)
    full = capture.color[f.frame_index].astype(float)
    small = full.reshape(180, 4, 320, 4, 3).mean(axis=(1, 3))
    assert np.abs(rgb.astype(float) - small).mean() < 6.0
    # the box is the estimate's, a quarter the size; the true grasp point lies inside it
    np.testing.assert_allclose(f.box_xyxy, np.asarray(est.box_xyxy) / 4.0)
    x0, y0, x1, y1 = f.box_xyxy
    assert 0 <= x0 < x1 <= 320 and 0 <= y0 < y1 <= 180
    assert x0 <= f.uv_true[0] <= x1 and y0 <= f.uv_true[1] <= y1
    # K is scaled with the image: the true handle projects where the full-size K puts it, over 4
    p_C = np.linalg.inv(X_WC_true) @ X_WH[:, 3]
    uv_full = capture.K[:2, :2] @ (p_C[:2] / p_C[2]) + capture.K[:2, 2]
    np.testing.assert_allclose((uv_full + 0.5) / 4.0 - 0.5, f.uv_true, atol=1e-9)
    # the estimate, projected through the believed camera it was computed with, lands on the
    # handle in the image (the 2 cm pose error moves it in W, not in the picture)
    assert np.linalg.norm(f.uv_estimate - f.uv_true) < 3.0
    assert f.error_mm == pytest.approx(np.linalg.norm(np.asarray(est.p_WH) - X_WH[:3, 3]) * 1e3)
    assert 15.0 < f.error_mm < 25.0  # the 2 cm the robot does not know about
    assert f.box_source == est.box_source and f.box_score == est.box_score and f.found
    np.testing.assert_allclose(f.X_WC, capture.X_WC[f.frame_index])
    with pytest.raises(ValueError, match="width_px"):
        TrialFrameConfig(width_px=4)
    with pytest.raises(ValueError, match="jpeg_quality"):
        TrialFrameConfig(jpeg_quality=0)


def test_frames_round_trip_through_the_record_and_old_records_load_without(look, tmp_path):
    capture, est, X_WH, X_WC_true = look
    off = make_transform(None, [0.01, -0.02, 0.0])
    frames = [trial_frame(capture, est, stage="look", X_WC_true=X_WC_true, X_WH_true=X_WH, X_WH_true_believed=off @ X_WH),
              trial_frame(capture, est, stage="refine", X_WC_true=X_WC_true, X_WH_true=X_WH, X_WH_true_believed=X_WH,
                          config=TrialFrameConfig(width_px=160, jpeg_quality=60))]
    save_record(_builder_with(frames).build({"door": {}}), tmp_path / "new")
    back = load_record(tmp_path / "new")
    assert len(back.frames) == 2
    for a, b in zip(frames, back.frames):
        assert a.jpeg == b.jpeg and a.to_json() == b.to_json()
    assert (back.frames[1].width, back.frames[1].height) == (160, 90)
    assert back.frames[0].error_mm != back.frames[0].error_in_W_mm  # against the believed-frame truth
    assert read_frame_jpeg(tmp_path / "new" / "trial.npz", 1) == frames[1].jpeg
    with pytest.raises(ValueError, match=r"holds 2 frame\(s\) \(0..1\), not frame 2"):
        read_frame_jpeg(tmp_path / "new" / "trial.npz", 2)

    # a record written before frames were kept: no "frames" in its JSON, no images in its npz
    save_record(_builder_with([]).build({"door": {}}), tmp_path / "old")
    js = tmp_path / "old" / "trial.json"
    extra = json.loads(js.read_text())
    del extra["frames"]
    js.write_text(json.dumps(extra))
    assert load_record(tmp_path / "old").frames == []
    # a JSON naming a frame whose image is not in the npz is refused, naming it
    extra["frames"] = [frames[0].to_json()]
    js.write_text(json.dumps(extra))
    with pytest.raises(ValueError, match=FRAME_JPEG_KEY.format(0)):
        load_record(tmp_path / "old")
