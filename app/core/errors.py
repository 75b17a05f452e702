"""Every failure answers JSON ``{"detail": reason, "field": name | null}``; never a bare 500 for bad input."""

from __future__ import annotations

import json
import logging
import re

from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DataError
from starlette.exceptions import HTTPException as StarletteHTTPException
from sqlalchemy.orm.exc import StaleDataError

from app.services.pipeline_bridge import Unavailable
from pipeline.io.archive import shorten

log = logging.getLogger(__name__)

_FIELD = re.compile(r"^([A-Za-z_][\w.\[\]+-]*): ")


class ApiError(HTTPException):
    """An HTTP error that names the field to blame."""

    def __init__(self, status_code: int, detail: str, field: str | None = None, headers: dict | None = None):
        super().__init__(status_code=status_code, detail=detail, headers=headers)
        self.field = field


class StoredDataUnreadable(Exception):
    """A stored blob the service cannot read back (deleted from the data dir, or damaged on disk): the
    server's fault, not the request's, answered 500 with what is wrong and how to find the others."""


class BodyTooLarge(ApiError):
    def __init__(self, limit_bytes: int):
        super().__init__(413, f"request body exceeds the upload limit of {limit_bytes} bytes "
                              f"({limit_bytes / 2**20:g} MB)", field="body")


def field_of(message: str) -> str | None:
    """``"X_WD: not orthonormal"`` -> ``"X_WD"`` (the pipeline's ValueError convention)."""
    m = _FIELD.match(message)
    return m.group(1) if m else None


def invalid(message: str, prefix: str | None = None, status_code: int = 422) -> ApiError:
    """A pipeline ValueError as a 4xx naming the field (optionally under ``prefix``, e.g. ``spec``), cut to a
    few hundred characters (a library's message may echo the input)."""
    message = shorten(message)
    field = field_of(message)
    if prefix:
        field = f"{prefix}.{field}" if field else prefix
        message = f"{prefix}.{message}" if field_of(message) else f"{prefix}: {message}"
    return ApiError(status_code, message, field=field)


def _json(status: int, detail: str, field: str | None = None, headers=None, **extra) -> JSONResponse:
    return JSONResponse({"detail": detail, "field": field, **extra}, status_code=status, headers=headers)


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(StarletteHTTPException)  # also Starlette's own 404/405 and the static files' 404
    async def _http(request: Request, exc: StarletteHTTPException):
        detail = exc.detail if isinstance(exc.detail, str) else json.dumps(exc.detail)
        return _json(exc.status_code, detail, getattr(exc, "field", None), headers=getattr(exc, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        errors = []
        for err in exc.errors():
            loc = [str(p) for p in err.get("loc", ()) if p not in ("body",)]
            errors.append({"field": ".".join(loc) or "body", "message": err.get("msg", "invalid")})
        first = errors[0] if errors else {"field": "body", "message": "invalid request"}
        return _json(422, f"{first['field']}: {first['message']}", first["field"], errors=errors)

    @app.exception_handler(ValueError)
    async def _value(request: Request, exc: ValueError):
        message = shorten(str(exc) or "invalid value")
        return _json(422, message, field_of(message))

    @app.exception_handler(StaleDataError)
    async def _stale(request: Request, exc: StaleDataError):
        return _json(409, "the resource was changed by another write; fetch it again and retry", "version")

    @app.exception_handler(DataError)
    async def _data(request: Request, exc: DataError):
        # The database refused a value the schema let through (a number out of its column's range).
        return _json(422, f"body: a value is out of range for the database ({type(exc.orig).__name__})")

    @app.exception_handler(StoredDataUnreadable)
    async def _unreadable(request: Request, exc: StoredDataUnreadable):
        return _json(500, f"{exc} (a verify-blobs job lists every damaged blob)")

    @app.exception_handler(Unavailable)
    async def _unavailable(request: Request, exc: Unavailable):
        return _json(501, str(exc))
