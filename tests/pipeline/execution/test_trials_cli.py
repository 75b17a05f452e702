"""``doorkit trials`` end to end on two doors (resumed, a mode added, 1 vs 2 workers) and
``doorkit trial`` on a door of the sample office map. Real physics, few trials."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.cli import main
from pipeline.execution.record import load_record
from pipeline.execution.trials import read_trials_jsonl

OFFICE = Path(__file__).resolve().parents[3] / "maps" / "office"
TIMINGS = ("wall_time_s", "real_time_factor", "cpu_time_s")


def _trials(out: Path, *extra: str) -> int:
    return main(["trials", "--n", "2", "--seed", "0", "--out", str(out), "--no-progress", *extra])


def _lines(out: Path) -> list[dict]:
    """The whole lines of trials.jsonl (a torn one left by a killed run is skipped)."""
    lines = []
    for line in (out / "trials.jsonl").read_text().splitlines():
        try:
            lines.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return lines


def _without_timings(d: dict) -> dict:
    return {k: v for k, v in d.items() if k not in TIMINGS}


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory):
    out = tmp_path_factory.mktemp("trials_w1")
    assert _trials(out, "--modes", "prior", "--workers", "1") == 0
    return out


def test_trials_writes_lines_report_and_plots_and_resumes_without_duplicates(one_worker, capsys):
    out = one_worker
    first = _lines(out)
    assert sorted((d["index"], d["variant"]) for d in first) == [(0, "prior"), (1, "prior")]
    assert all(d["mode"] == "prior" and d["compliance"] and d["sim_time_s"] > 0 for d in first)
    for name in ("report.json", "report.md", "success_vs_prior_error.png", "sample_force.png", "sample_leaf_angle.png"):
        assert (out / name).stat().st_size > 0, name
    assert len(load_record(out / "sample_trial", "door0_prior")) > 100  # door 0 of the first variant, recorded
    # scenes are dressed by default: each line names what was around its door, and the sweep's settings say so
    assert all(d["scene"] and d["scene"] != "plain" for d in first)
    assert json.loads((out / "trials_settings.json").read_text())["scene"] == "dressed"
    assert "what was around the door" in (out / "report.md").read_text()

    capsys.readouterr()
    assert _trials(out, "--modes", "prior", "--workers", "1", "--json") == 0  # nothing left to run
    report = json.loads(capsys.readouterr().out)
    assert report["meta"]["resumed_trials"] == 2 and report["variants"]["prior"]["n"] == 2
    assert _lines(out) == first

    with (out / "trials.jsonl").open("a") as f:
        f.write('{"variant": "oracle", "prior_scale": 1.0, "cpu_ti')  # as a killed run leaves it
    assert _trials(out, "--modes", "prior,oracle", "--workers", "1", "--json") == 0  # a mode added: only it runs
    report = json.loads(capsys.readouterr().out)
    lines = _lines(out)
    assert lines[:2] == first and len(lines) == 4
    assert sorted((d["index"], d["variant"]) for d in lines[2:]) == [(0, "oracle"), (1, "oracle")]
    assert list(report["variants"]) == ["prior", "oracle"] and report["meta"]["resumed_trials"] == 2
    paired = {e.result.index: e.result.seed for e in read_trials_jsonl(out / "trials.jsonl").values()}
    assert {d["index"]: d["seed"] for d in lines} == paired  # the same seed for a door in every mode
    md = (out / "report.md").read_text()
    assert "| prior |" in md and "| oracle |" in md and "Wilson" in md

    assert _trials(out, "--modes", "prior", "--workers", "1", "--seed", "1") == 2  # other seed: refused
    assert _trials(out, "--modes", "prior", "--workers", "1", "--scene", "plain") == 2  # another scene: refused


def test_two_workers_give_the_same_trials_as_one(one_worker, tmp_path):
    assert _trials(tmp_path, "--modes", "prior", "--workers", "2") == 0
    one = {(d["index"], d["variant"]): _without_timings(d) for d in _lines(one_worker) if d["variant"] == "prior"}
    two = {(d["index"], d["variant"]): _without_timings(d) for d in _lines(tmp_path)}
    assert set(one) == set(two) == {(0, "prior"), (1, "prior")}
    assert one == two


def test_ray_backend_gives_the_same_trials_as_the_pool(one_worker, tmp_path):
    assert _trials(tmp_path, "--modes", "prior", "--workers", "2", "--backend", "ray") == 0  # a local Ray
    pool = {(d["index"], d["variant"]): _without_timings(d) for d in _lines(one_worker) if d["variant"] == "prior"}
    on_ray = {(d["index"], d["variant"]): _without_timings(d) for d in _lines(tmp_path)}
    assert set(on_ray) == {(0, "prior"), (1, "prior")}
    assert {k: json.dumps(v, sort_keys=True) for k, v in on_ray.items()} == \
        {k: json.dumps(v, sort_keys=True) for k, v in pool.items()}  # byte-identical apart from timings
    assert json.loads((tmp_path / "report.json").read_text())["meta"]["backend"] == "ray"


def test_trial_on_an_office_door_writes_its_record_result_and_plots(tmp_path, capsys):
    rc = main(["trial", "--door", str(OFFICE / "doors" / "office-n1.json"), "--map", str(OFFICE / "office.yaml"),
               "--mode", "perception", "--seed", "3", "--out", str(tmp_path), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert rc == (0 if summary["success"] else 1)
    assert summary["face"] == "+y" and summary["mode"] == "perception" and summary["estimate_found"] is True
    for name in ("trial.npz", "trial.json", "result.json", "force.png", "leaf_angle.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    record = load_record(tmp_path)
    assert record.meta["result"]["success"] == summary["success"] and record.estimates
    assert record.arrays["leaf_angle_rad"].max() * 180 / 3.141592653589793 == pytest.approx(summary["max_leaf_angle_deg"])
    assert json.loads((tmp_path / "result.json").read_text())["start_xytheta"] == summary["start_xytheta"]


def test_trial_refuses_bad_input_with_exit_code_2(tmp_path, capsys):
    door, office_map = str(OFFICE / "doors" / "office-n1.json"), str(OFFICE / "office.yaml")
    assert main(["trial", "--door", door, "--map", office_map, "--base-pose", "1,2", "--out", str(tmp_path)]) == 2
    assert "--base-pose" in capsys.readouterr().err
    assert main(["trial", "--door", door, "--map", office_map, "--base-pose", "1.975,4.5,1.5708", "--face", "+y",
                 "--out", str(tmp_path)]) == 2
    assert "other" in capsys.readouterr().err
    assert main(["trial", "--door", str(tmp_path / "none.json"), "--map", office_map, "--out", str(tmp_path)]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["trials", "--modes", "prior,blind", "--out", str(tmp_path)]) == 2
    assert main(["trials", "--modes", "prior", "--prior-scale", "1,x", "--out", str(tmp_path)]) == 2


def test_a_sweep_never_mixes_renderers_or_sensors(tmp_path, capsys):
    # a sweep written before --renderer and --sensor existed: ray-cast frames, the i.i.d. sensor
    (tmp_path / "trials_settings.json").write_text(json.dumps({"seed": 0, "detector": "learned"}))
    assert _trials(tmp_path, "--modes", "perception", "--workers", "1") == 2  # the defaults: mujoco, realistic
    err = capsys.readouterr().err
    assert "'renderer': 'mujoco'" in err and "--restart" in err
    assert _trials(tmp_path, "--modes", "perception", "--renderer", "raycast", "--workers", "1") == 2
    assert "'sensor': 'd435i-realistic'" in capsys.readouterr().err
    assert not (tmp_path / "trials.jsonl").exists()


def test_gross_map_errors_name_each_door_share_its_other_draws_and_count_by_kind(one_worker, tmp_path):
    # seed 0: door 0's map has its handle 10 cm too high, door 1's only the bounded pose error
    assert _trials(tmp_path, "--modes", "prior", "--workers", "1", "--map-errors", "gross", "--scene", "plain",
                   "--no-pass") == 0
    gross = {d["index"]: d for d in _lines(tmp_path)}
    bounded = {d["index"]: d for d in _lines(one_worker) if d["variant"] == "prior"}
    assert [gross[i]["map_error"] for i in (0, 1)] == ["handle_height +0.10 m", "none"]
    assert all(d["map_error"] == "none" for d in bounded.values())  # --map-errors bounded: no gross error
    for i in (0, 1):  # the same door, dynamics, localisation, arm and camera errors
        assert gross[i]["seed"] == bounded[i]["seed"] and gross[i]["label"] == bounded[i]["label"]
        assert gross[i]["dynamics"] == bounded[i]["dynamics"]
        for k in ("joint_offsets_rad", "camera_error", "start_guess_xytheta", "odometry_radius_error"):
            assert gross[i]["errors"][k] == bounded[i]["errors"][k], k
    assert gross[0]["prior_error_mm"] > 70.0 > bounded[0]["prior_error_mm"]
    assert gross[1]["prior_error_mm"] == bounded[1]["prior_error_mm"]
    assert json.loads((tmp_path / "trials_settings.json").read_text())["map_errors"] == "gross"
    report = json.loads((tmp_path / "report.json").read_text())
    rows = report["variants"]["prior"]["by_map_error"]
    assert {k: r["n"] for k, r in rows.items()} == {"handle_height": 1, "none": 1}
    assert rows["handle_height"]["opened"] == int(bool(gross[0]["opened"])) and rows["none"]["passed"] is None
    assert "## By gross map error" in (tmp_path / "report.md").read_text()
    assert _trials(tmp_path, "--modes", "prior", "--workers", "1", "--scene", "plain", "--no-pass") == 2  # bounded: refused


def test_gross_error_options_are_checked_and_need_gross_map_errors(tmp_path, capsys):
    for extra, says in ((("--map-errors", "gross", "--gross-kinds", "swing,bogus"), "kinds: must be"),
                        (("--map-errors", "gross", "--gross-share", "1.5"), "share: must be in [0, 1]"),
                        (("--gross-share", "0.5"), "need --map-errors gross"),
                        (("--map-errors", "bounded", "--gross-kinds", "swing"), "need --map-errors gross"),
                        (("--swing-probe", "sometimes"), "invalid choice")):
        try:
            code = _trials(tmp_path / "out", *extra)
        except SystemExit as e:  # argparse refuses a choice itself
            code = e.code
        assert code == 2, extra
        assert says in capsys.readouterr().err, extra
        assert not (tmp_path / "out" / "trials.jsonl").exists()  # refused before any trial ran
