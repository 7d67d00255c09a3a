"""API keys, the same rule for both transports.

When ``Settings.api_keys`` is not empty, plans (REST ``POST /v1/plan``, gRPC
``Plan``) and ``/metrics`` need one of the keys, sent as ``x-api-key: KEY`` or
``Authorization: Bearer KEY`` (HTTP header or gRPC metadata); health and
readiness stay open. Keys are compared in constant time.
"""

from __future__ import annotations

import hmac
from typing import Any

from service.core.errors import Unauthenticated


def api_key_of(headers: Any) -> str | None:
    """The key from ``x-api-key: K`` or ``Authorization: Bearer K`` (HTTP headers or gRPC metadata)."""
    key = headers.get("x-api-key")
    if key:
        return key.strip()
    authorization = headers.get("authorization") or ""
    scheme, _, credentials = authorization.partition(" ")
    if scheme.lower() == "bearer" and credentials.strip():
        return credentials.strip()
    return None


def key_is_valid(key: str | None, keys: tuple[str, ...]) -> bool:
    """Constant-time comparison against every configured key."""
    if key is None:
        return False
    valid = False
    for candidate in keys:
        valid |= hmac.compare_digest(key.encode(), candidate.encode())
    return valid


def check_api_key(headers: Any, keys: tuple[str, ...]) -> None:
    if keys and not key_is_valid(api_key_of(headers), keys):
        raise Unauthenticated(
            "api_key", "a valid API key is required: send 'x-api-key: KEY' or 'Authorization: Bearer KEY'"
        )
