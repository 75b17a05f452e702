"""detect_handle on the simulator's doors (pipeline.sim): a seeded sweep stays under error bounds,
and ``doorkit detect --json`` prints the contract's estimate."""

import json

import numpy as np
import pytest

import pipeline.sim as sim
from pipeline.cli import main
from pipeline.perception.config import DetectConfig
from pipeline.perception.detect import detect_handle

CONFIG = sim.SimConfig(render_color="flat")  # colour is unused by the prior-box pipeline


def test_seeded_sweep_stays_under_error_bound():
    errors, paper_errors = [], []
    for seed in range(10):
        sample = sim.simulate(seed, CONFIG)
        est = detect_handle(sample.capture, sample.prior)
        assert est.found, (seed, est.reason)
        assert est.handle_type == sample.truth.handle_type
        errors.append(np.linalg.norm(est.p_WH - sample.truth.p_WH))
        assert np.degrees(np.arccos(np.clip(est.n_W @ sample.truth.n_W, -1, 1))) < 2.0
        paper = detect_handle(sample.capture, sample.prior, config=DetectConfig(method="paper"))
        if paper.found:
            paper_errors.append(np.linalg.norm(paper.p_WH - sample.truth.p_WH))
    errors = np.array(errors) * 1e3
    # measured on these 10 doors: mean 0.32, median 0.29, max 0.89 mm; a 1 mm bias in any direction
    # puts the mean at >= 1.0 mm
    assert errors.mean() < 0.6 and np.median(errors) < 0.5 and errors.max() < 1.5, errors.round(2)
    assert errors.mean() < np.mean(paper_errors) * 1e3


def test_multi_frame_capture_is_fused():
    sample = sim.simulate(3, CONFIG, n_frames=3)
    est = detect_handle(sample.capture, sample.prior)
    assert est.found and est.frame_index in (0, 1, 2)
    assert np.linalg.norm(est.p_WH - sample.truth.p_WH) < 0.003


def test_detect_command_prints_contract_json(tmp_path, capsys):
    sample = sim.simulate(5, CONFIG)
    sim.save_sample(tmp_path, "door", sample)
    code = main(["detect", str(tmp_path / "door.npz"), "--door", str(tmp_path / "door.door.json"),
                 "--detector", "prior", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["found"] is True
    for key in ("found", "reason", "p_WH", "n_W", "X_WH", "plane_W", "box_xyxy", "n_points", "sigma_p_m",
                "method", "timing_ms", "handle_type", "detector", "frame_index", "sigma_n_rad", "normal_source"):
        assert key in out
    assert out["normal_source"] == "leaf" and 0 < out["sigma_n_rad"] < 0.01
    # the human-readable line says the normal's sigma and source too
    assert main(["detect", str(tmp_path / "door.npz"), "--door", str(tmp_path / "door.door.json"),
                 "--detector", "prior"]) == 0
    assert "sigma_n" in capsys.readouterr().out
    assert set(out["timing_ms"]) == {"select", "plane", "box", "points", "cluster", "refine", "fuse", "total"}
    assert np.linalg.norm(np.array(out["p_WH"]) - sample.truth.p_WH) < 0.005
    # small by default: the cluster's pixels only with --with-pixels
    assert "cluster_uv" not in out and out["cluster_uv_count"] > 30
    code = main(["detect", str(tmp_path / "door.npz"), "--door", str(tmp_path / "door.door.json"),
                 "--detector", "prior", "--json", "--with-pixels"])
    full = json.loads(capsys.readouterr().out)
    assert len(full["cluster_uv"]) == out["cluster_uv_count"] and full["p_WH"] == out["p_WH"]
    code = main(["detect", str(tmp_path / "door.npz"), "--detector", "prior", "--json"])
    assert code == 2 and "needs --door" in capsys.readouterr().err


@pytest.mark.parametrize("seed", [2, 7])
def test_cluster_uv_pixels_lie_on_the_true_handle(seed):
    sample = sim.simulate(seed, CONFIG, n_frames=2)
    est = detect_handle(sample.capture, sample.prior)
    assert est.found, est.reason
    uv = est.cluster_uv
    assert uv is not None and uv.ndim == 2 and uv.shape[1] == 2 and 0 < len(uv) <= 4000
    assert np.issubdtype(uv.dtype, np.integer)
    i = est.frame_index
    x0, y0, x1, y1 = est.box_xyxy
    assert np.all((uv[:, 0] >= x0) & (uv[:, 0] <= x1) & (uv[:, 1] >= y0) & (uv[:, 1] <= y1))
    # the pixels are the handle's: on its rendered mask, and their depth deprojects onto it in W
    on_mask = sample.truth.handle_mask[i][uv[:, 1], uv[:, 0]]
    assert on_mask.mean() > 0.9, on_mask.mean()
    intr = sample.capture.intrinsics
    z = sample.capture.depth[i][uv[:, 1], uv[:, 0]].astype(float) * sample.capture.depth_scale
    assert np.all(z > 0)
    p_C = np.stack([(uv[:, 0] - intr.cx) * z / intr.fx, (uv[:, 1] - intr.cy) * z / intr.fy, z], axis=1)
    X_WC = sample.capture.camera_pose(i)
    p_W = p_C @ X_WC[:3, :3].T + X_WC[:3, 3]
    handle = sample.truth.door.handle_on(sample.truth.face)
    reach = (handle.length or 0.0) / 2 + handle.standoff + handle.radius + 0.01  # grasp point to any handle part
    assert np.linalg.norm(p_W - sample.truth.p_WH, axis=1).max() < reach
    # the cluster's pixels carry over to the contract JSON as [[u, v], ...]
    assert est.to_json()["cluster_uv"] == uv.tolist()


def test_cluster_uv_is_subsampled_evenly():
    from pipeline.perception.detect import _subsample_uv

    uv = np.stack(np.meshgrid(np.arange(100), np.arange(90)), axis=-1).reshape(-1, 2)  # 9000 pixels
    sub = _subsample_uv(uv, 4000)
    assert len(sub) <= 4000 and len(sub) >= 2900 and sub.dtype == np.int32
    assert sub[:, 0].min() == 0 and sub[:, 1].max() >= 88  # spans the whole cluster
    assert len(_subsample_uv(uv[:10], 4000)) == 10


def test_depth_streamed_at_half_the_colour_resolution_still_finds_the_handle():
    """A RealSense streaming 1280×720 colour beside depth aligned at 640×360: the capture takes depth to
    colour's pixels (nearest), and the handle is found within 5 mm of the truth against the map's prior."""
    from pipeline.io.capture import capture_from_arrays

    for seed in (1, 4, 7):
        sample = sim.simulate(seed, sim.SimConfig(image_width=1280, image_height=720, render_color="flat"))
        c = sample.capture
        half = capture_from_arrays({"color": c.color, "depth": c.depth[:, ::2, ::2], "K": c.K,
                                    "depth_scale": np.float64(c.depth_scale), "X_WC": c.X_WC})
        assert half.depth.shape == c.depth.shape
        est = detect_handle(half, sample.prior)
        assert est.found, (seed, est.reason)
        assert np.linalg.norm(est.p_WH - sample.truth.p_WH) < 0.005, seed
