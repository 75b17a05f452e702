"""schemathesis against the OpenAPI schema: generated requests (valid and invalid) never get a 5xx.

The budget is per operation and generation mode (schema-valid and schema-violating): ``--fuzz-cases N``
or DOORKIT_FUZZ_CASES, 10 inside ``make test`` (the default), 1,000 in ``make fuzz``. Each run draws a
fresh seed, printed in the "fuzz seeds" section at the end of the run and in any failure;
``--fuzz-seed S`` or DOORKIT_FUZZ_SEED=S replays a run (the same seed, budget and code generate the
same cases). (schemathesis' own pytest loader does not run under this pytest, so the cases
are driven with hypothesis here.)
"""

from __future__ import annotations

import json
import os
import secrets
import time

import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, seed, settings

from api_helpers import OFFICE, npz_bytes, office_map_files, synthetic_capture_arrays
from app.core.config import Settings
from app.main import create_app

DEFAULT_CASES = 10  # per operation and mode: 56 operations x 2 modes x 10 = 1,120 cases per backend, ~20 s each


def _seed(client: TestClient) -> None:
    """Something at id 1 of every resource, so generated ids hit real rows too."""
    m = client.post("/api/maps", files=office_map_files()).json()
    spec = json.loads(sorted((OFFICE / "doors").glob("*.json"))[0].read_text())
    door = client.post("/api/doors", json={"map_id": m["id"], "spec": spec}).json()
    client.post("/api/robots", json={"name": "fuzz", "map_id": m["id"], "target_door_id": door["id"]})
    cap = client.post("/api/captures", files={"file": ("c.npz", npz_bytes(**synthetic_capture_arrays()))}).json()
    client.post(f"/api/doors/{door['id']}/detect", json={"capture_id": cap["id"]})


def _option(request, name: str, env: str) -> int | None:
    value = request.config.getoption(name, default=None)
    if value is None and os.environ.get(env):
        value = int(os.environ[env])
    return value


def test_no_server_errors(database_url, backend, tmp_path, request):
    cases = _option(request, "--fuzz-cases", "DOORKIT_FUZZ_CASES") or DEFAULT_CASES
    pinned = _option(request, "--fuzz-seed", "DOORKIT_FUZZ_SEED")
    base_seed = pinned if pinned is not None else secrets.randbits(32)
    request.node.user_properties.append(("fuzz_seed", base_seed))
    replay = f"replay: DOORKIT_FUZZ_SEED={base_seed} pytest tests/app/test_api_fuzz.py -k {backend} --fuzz-cases {cases}"
    print(f"fuzz seed {base_seed}, {cases} cases per operation and mode ({replay})")
    app = create_app(Settings(data_dir=tmp_path / "data", database_url=database_url, viser_enabled=False,
                              web_dir=tmp_path / "no-web", max_upload_mb=2))
    failures: list[str] = []
    counted: dict[str, int] = {}
    seconds: dict[str, float] = {}
    with TestClient(app) as client:  # lifespan: migrations, services
        _seed(client)
        schema = schemathesis.openapi.from_asgi("/api/openapi.json", app)
        operations = [result.ok() for result in schema.get_all_operations()]
        runs = [(op, mode) for op in operations for mode in schemathesis.GenerationMode]
        for k, (operation, mode) in enumerate(runs):
            key = f"{operation.method.upper()} {operation.path} {mode.value}"
            counted[key] = 0
            started = time.perf_counter()

            @given(case=operation.as_strategy(generation_mode=mode))
            @settings(max_examples=cases, deadline=None, derandomize=False, database=None,
                      suppress_health_check=list(HealthCheck))
            @seed(base_seed + k)  # each run its own stream, all of them fixed by the one printed seed
            def run(case):
                counted[key] += 1
                try:
                    response = case.call()
                except Exception as exc:  # noqa: BLE001 - an exception out of the app is a 500 to report
                    failures.append(f"{case.method} {case.formatted_path} {mode.value} raised {type(exc).__name__}: {exc}")
                    return
                if response.status_code >= 500:
                    failures.append(f"{case.method} {case.formatted_path} {mode.value} -> {response.status_code}: "
                                    f"{response.text[:300]}")

            run()
            seconds[key] = time.perf_counter() - started
    total = sum(counted.values())
    slowest = sorted(seconds, key=seconds.get, reverse=True)[:5]
    print(f"fuzz: {total} cases over {len(operations)} operations in {sum(seconds.values()):.0f} s; slowest: "
          + ", ".join(f"{k} {seconds[k]:.1f} s" for k in slowest))
    # every operation and mode ran its budget, less only where hypothesis ran out of distinct cases
    # (an operation without parameters has few); none ran none
    starved = [key for key, n in counted.items() if n == 0]
    assert not starved, f"no cases generated for {starved} ({replay})"
    assert total >= 0.5 * cases * len(runs), (total, cases, len(runs))
    assert not failures, f"{len(failures)} server errors ({replay}):\n" + "\n".join(failures[:20])
