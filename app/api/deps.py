"""FastAPI dependencies (``Annotated`` aliases): database session, settings, services, write auth, versions."""

from __future__ import annotations

import hmac
import re
from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Form, Header, Path, Query, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from app.core.config import Settings
from app.core.errors import ApiError
from app.services.blobs import BlobStore

_READ_METHODS = {"GET", "HEAD", "OPTIONS"}
_bearer = HTTPBearer(auto_error=False, description="DOORKIT_API_TOKEN; required for writes when configured")


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_session(request: Request) -> Iterator[Session]:
    """One session per request. Routes commit once at the end; anything raised before rolls back."""
    session = request.app.state.session_factory()
    try:
        yield session
    finally:
        session.close()


def get_blobs(request: Request) -> BlobStore:
    return request.app.state.blobs


def get_services(request: Request):
    return request.app.state.services


def token_ok(settings: Settings, presented: str | None) -> bool:
    if not settings.api_token:
        return True
    return presented is not None and hmac.compare_digest(presented.encode(), settings.api_token.encode())


def check_write_auth(request: Request,
                     credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> None:
    """Reads are open; writes need ``Authorization: Bearer <DOORKIT_API_TOKEN>`` when a token is configured."""
    if request.method in _READ_METHODS:
        return
    settings: Settings = request.app.state.settings
    if not settings.api_token:
        return
    if credentials is None:
        raise ApiError(401, "writes need Authorization: Bearer <token>", "Authorization",
                       headers={"WWW-Authenticate": "Bearer"})
    if not token_ok(settings, credentials.credentials):
        raise ApiError(403, "the bearer token is not valid", "Authorization")


MAX_ID = 2**31 - 1  # ids are 32-bit integers on PostgreSQL
PathId = Annotated[int, Path(ge=1, le=MAX_ID)]
QueryId = Annotated[int | None, Query(ge=1, le=MAX_ID)]
FormId = Annotated[int | None, Form(ge=1, le=MAX_ID)]
Limit = Annotated[int, Query(ge=1, le=500)]
Offset = Annotated[int, Query(ge=0, le=1_000_000_000)]

SessionDep = Annotated[Session, Depends(get_session)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
BlobsDep = Annotated[BlobStore, Depends(get_blobs)]
ServicesDep = Annotated[object, Depends(get_services)]
IfMatch = Annotated[str | None, Header(description='expected version, e.g. "3" (from the ETag)')]

_ETAG = re.compile(r'^\s*(?:W/)?"?(\d{1,18})"?\s*$')


def expected_version(if_match: str | None, body_version: int | None) -> int:
    """The version the client believes current: If-Match header or body ``version``; 428 when neither."""
    if if_match is not None:
        m = _ETAG.match(if_match)
        if not m:
            raise ApiError(400, 'If-Match: expected a version like "3"', "If-Match")
        version = int(m.group(1))
        if body_version is not None and body_version != version:
            raise ApiError(400, "version: body version and If-Match disagree", "version")
        return version
    if body_version is None:
        raise ApiError(428, "If-Match: send the version you are editing (If-Match header or body 'version')",
                       "If-Match")
    return body_version


def check_version(current: int, expected: int, what: str) -> None:
    if current != expected:
        raise ApiError(409, f"version: {what} is at version {current}, not {expected}; fetch it again and retry",
                       "version")


def etag(version: int) -> dict[str, str]:
    return {"ETag": f'"{version}"'}
