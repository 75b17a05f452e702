"""The fleet load test, small: 2 robots and 1 operator against 2 workers on a throw-away PostgreSQL for a
few seconds. Every frame is answered or reported dropped, no edit is lost, plans are built, and the
planner processes' CPU is counted (the table's numbers come from `python -m app.bench_fleet` by hand)."""

from __future__ import annotations

import json

from app import bench_fleet


def test_a_short_fleet_run_accounts_for_every_frame_and_edit(capsys):
    assert bench_fleet.main(["--robots", "2", "--operators", "1", "--workers", "2", "--duration", "6",
                             "--width", "320", "--height", "180", "--json"]) == 0
    (report,) = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["workers"] == 2 and report["frames_sent"] >= 2 * 2 * 5  # 2 robots at 2 Hz for ≈ 6 s
    assert report["silent_drops"] == 0 and report["frame_errors"] == 0
    assert report["frames_answered"] + report["frames_dropped"] == report["frames_sent"]
    assert report["lost_updates"] == 0 and report["edits"] + report["conflicts_409"] >= 1
    assert report["plans"] >= 1 and report["plan_failures"] == 0
    assert len(report["cpu_per_worker"]) == 2 and report["cpu_planners"] > 0
    assert report["latency_ms"]["p50"] is not None
