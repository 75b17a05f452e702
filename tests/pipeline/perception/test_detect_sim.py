"""detect_handle on the simulator's doors (pipeline.sim): a seeded sweep stays under error bounds,
and ``doorkit detect --json`` prints the contract's estimate."""

import json

import numpy as np
import pytest

sim = pytest.importorskip("pipeline.sim")

from pipeline.cli import main  # noqa: E402
from pipeline.perception.detect import DetectConfig, detect_handle  # noqa: E402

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
    assert errors.mean() < 1.5 and errors.max() < 5.0, errors.round(2)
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
                "method", "timing_ms", "handle_type", "detector", "frame_index"):
        assert key in out
    assert set(out["timing_ms"]) == {"select", "plane", "box", "points", "cluster", "refine", "fuse", "total"}
    assert np.linalg.norm(np.array(out["p_WH"]) - sample.truth.p_WH) < 0.005
    code = main(["detect", str(tmp_path / "door.npz"), "--detector", "prior", "--json"])
    assert code == 2 and "needs --door" in capsys.readouterr().err
