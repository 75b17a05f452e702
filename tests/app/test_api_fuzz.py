"""schemathesis against the OpenAPI schema: generated requests (valid and invalid) never get a 5xx.

``--fuzz-cases N`` (or DOORKIT_FUZZ_CASES) is the budget per backend, spread over every operation and
both generation modes (schema-valid and schema-violating): 100 inside ``make test``, 1,000 in ``make fuzz``.
(schemathesis' own pytest loader does not run under this pytest, so the cases are driven with hypothesis here.)
"""

from __future__ import annotations

import json
import math
import os

import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings

from api_helpers import OFFICE, npz_bytes, office_map_files, synthetic_capture_arrays
from app.core.config import Settings
from app.main import create_app


def _seed(client: TestClient) -> None:
    """Something at id 1 of every resource, so generated ids hit real rows too."""
    m = client.post("/api/maps", files=office_map_files()).json()
    spec = json.loads(sorted((OFFICE / "doors").glob("*.json"))[0].read_text())
    door = client.post("/api/doors", json={"map_id": m["id"], "spec": spec}).json()
    client.post("/api/robots", json={"name": "fuzz", "map_id": m["id"], "target_door_id": door["id"]})
    cap = client.post("/api/captures", files={"file": ("c.npz", npz_bytes(**synthetic_capture_arrays()))}).json()
    client.post(f"/api/doors/{door['id']}/detect", json={"capture_id": cap["id"]})


def test_no_server_errors(database_url, tmp_path, request):
    budget = request.config.getoption("--fuzz-cases", default=None) or int(os.environ.get("DOORKIT_FUZZ_CASES", "100"))
    app = create_app(Settings(data_dir=tmp_path / "data", database_url=database_url, viser_enabled=False,
                              web_dir=tmp_path / "no-web", max_upload_mb=2))
    failures: list[str] = []
    counted = {"cases": 0}
    with TestClient(app) as client:  # lifespan: migrations, services
        _seed(client)
        schema = schemathesis.openapi.from_asgi("/api/openapi.json", app)
        operations = [result.ok() for result in schema.get_all_operations()]
        runs = [(op, mode) for op in operations for mode in schemathesis.GenerationMode]
        per_run = max(1, math.ceil(budget / len(runs)))
        for operation, mode in runs:
            @given(case=operation.as_strategy(generation_mode=mode))
            @settings(max_examples=per_run, deadline=None, derandomize=True, database=None,
                      suppress_health_check=list(HealthCheck))
            def run(case):
                counted["cases"] += 1
                response = case.call()
                if response.status_code >= 500:
                    failures.append(f"{case.method} {case.formatted_path} {mode.value} -> {response.status_code}: "
                                    f"{response.text[:300]}")

            run()
    print(f"fuzz: {counted['cases']} cases over {len(operations)} operations")
    assert counted["cases"] >= min(budget, len(runs))
    assert not failures, "\n".join(failures[:20])
