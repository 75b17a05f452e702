"""Secrets out of the logs: a logging filter that blanks token-like query parameters in logged URLs.

The service takes its token only in headers (``Authorization: Bearer``); a client that still puts one
in a URL (``?token=...``) is refused, but uvicorn logs the request line (WebSocket lines on
``uvicorn.error``, HTTP on ``uvicorn.access``) before any route runs, so the value is blanked here.
"""

from __future__ import annotations

import logging
import re

# ?token= &access_token= &api_token= ... up to the next &, space, quote or end
_TOKEN_PARAM = re.compile(r"([?&](?:[A-Za-z0-9_.-]*token|auth|authorization|password|secret)=)[^&\s\"']*",
                          re.IGNORECASE)
REDACTED = "[redacted]"
LOGGERS = ("uvicorn.access", "uvicorn.error")


def redact_url_secrets(text: str) -> str:
    return _TOKEN_PARAM.sub(lambda m: m.group(1) + REDACTED, text)


class RedactTokens(logging.Filter):
    """Rewrites a record's message and string arguments with the secrets in URLs blanked."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = redact_url_secrets(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(redact_url_secrets(a) if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: redact_url_secrets(v) if isinstance(v, str) else v for k, v in record.args.items()}
        return True


def install_token_redaction(names: tuple[str, ...] = LOGGERS) -> None:
    """Put one RedactTokens on each of these loggers (logger filters survive uvicorn's dictConfig)."""
    for name in names:
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactTokens) for f in logger.filters):
            logger.addFilter(RedactTokens())
