"""A pipeline stage missing from the build is a 501 with the reason, never a made-up answer."""

from __future__ import annotations

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.core.errors import install_error_handlers
from app.services.pipeline_bridge import Unavailable, present, require


def test_require_names_the_missing_stage():
    with pytest.raises(Unavailable, match=r"pipeline\.no_such_stage\.run is not available in this build"):
        require("pipeline.no_such_stage", "run")
    with pytest.raises(Unavailable, match="has no no_such_function"):
        require("pipeline.geometry.se3", "no_such_function")
    assert require("pipeline.geometry.se3", "se3_distance").__name__ == "se3_distance"
    assert present("pipeline.geometry.se3") and not present("pipeline.no_such_stage")


def test_unavailable_is_answered_501_with_reason():
    app = FastAPI()
    install_error_handlers(app)

    @app.get("/needs-stage")
    def needs_stage():
        return require("pipeline.no_such_stage", "run")()

    r = TestClient(app).get("/needs-stage")
    assert r.status_code == 501
    assert "pipeline.no_such_stage.run is not available" in r.json()["detail"]
