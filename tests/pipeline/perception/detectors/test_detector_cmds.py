"""train-detector and eval-detector end to end on a tiny DoorDetect-layout folder."""

import json

from test_detector_dataset import write_doordetect

from pipeline.cli import main


def test_train_resume_and_eval(tmp_path, capsys):
    data = tmp_path / "data"
    write_doordetect(data, n=12, seed=1)
    out = tmp_path / "w.pt"
    ckpt = tmp_path / "w.ckpt"
    common = ["--data", str(data), "--out", str(out), "--checkpoint", str(ckpt), "--input-size", "64",
              "--batch", "4", "--threads", "1", "--close-mosaic", "1"]
    assert main(["train-detector", *common, "--epochs", "1"]) == 0
    assert out.exists() and ckpt.exists()
    assert main(["train-detector", *common, "--epochs", "2", "--resume"]) == 0
    log = [json.loads(line) for line in out.with_suffix(".log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log] == [1, 2]
    assert all(0.0 <= r["val_handle_ap50"] <= 1.0 for r in log)
    capsys.readouterr()
    assert main(["eval-detector", "--data", str(data), "--weights", str(out), "--split", "all", "--json",
                 "--threads", "1", "--timing-repeats", "2"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["n_images"] == 12 and report["split"] == "all"
    handle = next(c for c in report["classes"] if c["name"] == "handle")
    assert handle["n_truth"] == 11
    assert report["ms_per_frame_1280x720"] > 0 and report["ms_per_frame_at_input_size"] > 0
    assert report["input_size"] == 64
