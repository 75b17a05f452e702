"""``doorkit export-mcap``: the command writes what it is given and refuses bad files with a reason."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mcap_helpers import counts, on, pose_matrix, read_all  # this folder
from pipeline.cli import main


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    from pipeline.io.capture import save_capture
    from pipeline.io.door_spec import save_door_spec
    from pipeline.perception.config import DetectConfig
    from pipeline.perception.detect import detect_handle
    from pipeline.sim import SimConfig, simulate

    sample = simulate(11, SimConfig(image_width=320, image_height=180), n_frames=2)
    out = tmp_path_factory.mktemp("export")
    save_capture(out / "cap.npz", sample.capture)
    save_door_spec(out / "door.json", sample.prior)
    estimate = detect_handle(sample.capture, sample.prior, None, DetectConfig()).to_json()
    (out / "est.json").write_text(json.dumps(estimate))
    return out, estimate


def test_export_capture_door_and_estimate(files, capsys):
    out, estimate = files
    assert main(["export-mcap", str(out / "cap.npz"), "--door", str(out / "door.json"), "--estimate",
                 str(out / "est.json"), "--out", str(out / "rec.mcap"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    messages = read_all(out / "rec.mcap")
    assert report["counts"] == dict(counts(messages)) and report["bytes"] == (out / "rec.mcap").stat().st_size
    assert counts(messages)["/camera/color/image_raw"] == 2 and counts(messages)["/door/scene"] == 1
    (_, pose), = on(messages, "/handle/estimate")
    np.testing.assert_allclose(pose_matrix(pose.pose), estimate["X_WH"], atol=1e-12)


def test_export_refuses_bad_input_with_a_reason(files, capsys):
    out, _ = files
    (out / "bad.json").write_text('{"found": true, "X_WH": "nope"}')
    assert main(["export-mcap", str(out / "cap.npz"), "--estimate", str(out / "bad.json"), "--out",
                 str(out / "x.mcap")]) == 2
    assert "estimate.X_WH: not numeric" in capsys.readouterr().err
    assert main(["export-mcap", "--out", str(out / "x.mcap")]) == 2
    assert "give a capture" in capsys.readouterr().err
    assert main(["export-mcap", "--plan", str(out / "missing.json"), "--out", str(out / "x.mcap")]) == 2
    assert "plan: cannot read" in capsys.readouterr().err
