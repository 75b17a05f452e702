"""Detector jobs name files only where the service keeps its own (issue 25): ``init``, ``weights``,
``refiner``, ... from the shipped weights folder or earlier jobs' folders, a ``checkpoint`` only in
the jobs' folders, so a token holder cannot hand any server file to torch.load or overwrite one."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.services.jobs import SHIPPED_WEIGHTS_DIR, cli_args


@pytest.fixture
def dirs(tmp_path):
    jobs = tmp_path / "data" / "jobs"
    (jobs / "7").mkdir(parents=True)
    return jobs / "8" / "out", jobs


@pytest.mark.parametrize("params, field", [
    ({"init": "/etc/passwd"}, "params.init"),
    ({"init": "pipeline/perception/detectors/weights/../../../../../etc/passwd"}, "params.init"),
    ({"backbone_weights": "/tmp/elsewhere.pt"}, "params.backbone_weights"),
    ({"checkpoint": "/tmp/overwrite-me.ckpt"}, "params.checkpoint"),
    ({"checkpoint": str(SHIPPED_WEIGHTS_DIR / "handlenet.pt")}, "params.checkpoint"),  # read-only folder
])
def test_train_detector_paths_outside_the_service_folders_are_refused(params, field, dirs):
    out, jobs = dirs
    with pytest.raises(ValueError, match=field):
        cli_args("train-detector", params, out, jobs)


def test_shipped_weights_and_earlier_jobs_are_allowed(dirs):
    out, jobs = dirs
    args = cli_args("train-detector", {"init": "pipeline/perception/detectors/weights/handlenet.pt",
                                       "checkpoint": str(jobs / "7" / "checkpoint.ckpt"), "resume": True}, out, jobs)
    assert args[args.index("--init") + 1] == str(SHIPPED_WEIGHTS_DIR / "handlenet.pt")
    assert args[args.index("--checkpoint") + 1] == str((jobs / "7" / "checkpoint.ckpt").resolve())
    # no checkpoint named: the job's own folder, not the repository's shared checkpoints/
    args = cli_args("train-detector", {"epochs": 1}, out, jobs)
    assert Path(args[args.index("--checkpoint") + 1]) == out.with_name("checkpoint.ckpt")
    args = cli_args("eval-detector", {"weights": str(jobs / "7" / "out"), "refiner": "none"}, out, jobs)
    assert args[args.index("--refiner") + 1] == "none"
    with pytest.raises(ValueError, match="params.weights"):
        cli_args("eval-detector", {"weights": "/root/.ssh/id_rsa"}, out, jobs)


def test_the_api_refuses_such_a_job_naming_the_field(client):
    r = client.post("/api/jobs", json={"kind": "train-detector", "params": {"init": "/etc/passwd"}})
    assert r.status_code == 422, r.text
    assert "params.init" in r.text
    assert client.get("/api/jobs").json() == []  # nothing queued
