"""FastAPI dependencies: the runtime, the settings and the bearer-token check."""
from __future__ import annotations

import ipaddress
import secrets
from typing import Annotated
from urllib.parse import urlsplit

from fastapi import Depends, HTTPException, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.requests import HTTPConnection

from server.runtime import Runtime
from server.settings import Settings, is_loopback

_bearer = HTTPBearer(auto_error=False, description="the token printed by `curiosom run`")


def get_runtime(conn: HTTPConnection) -> Runtime:
    return conn.app.state.runtime


def get_settings(conn: HTTPConnection) -> Settings:
    return conn.app.state.settings


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]
SettingsDep = Annotated[Settings, Depends(get_settings)]


def token_ok(settings: Settings, given: str | None) -> bool:
    """Constant-time comparison, so the token cannot be guessed byte by byte from timing."""
    if not given or settings.token is None:
        return False
    # surrogatepass: a lone surrogate (valid in JSON, not in UTF-8) is just a wrong token
    return secrets.compare_digest(given.encode("utf-8", "surrogatepass"), settings.token.encode())


def require_token(conn: HTTPConnection, settings: SettingsDep,
                  creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> None:
    # A browser cannot send the bearer header across origins without a CORS grant, which the
    # daemon never gives; refusing a foreign Origin as well keeps that true if a proxy or a
    # future middleware ever did (the same rule as the websockets').
    if not origin_allowed(conn, settings):
        raise HTTPException(status.HTTP_403_FORBIDDEN, f"origin {conn.headers.get('origin')!r} not allowed")
    if creds is None or not token_ok(settings, creds.credentials):
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "missing or wrong bearer token",
                            headers={"WWW-Authenticate": "Bearer"})


Authorized = Depends(require_token)


WILDCARD_HOSTS = ("0.0.0.0", "::", "")


def host_allowed(host: str | None, settings: Settings) -> bool:
    """The Host header names this daemon (a DNS-rebinding page sends its own domain).

    Allowed: loopback names and addresses, the configured ``host``, ``allowed_hosts``, and on a
    wildcard bind (0.0.0.0, ::) any IP address (a rebinding attack needs a domain name).
    """
    if not host:
        return False
    try:
        parts = urlsplit("//" + host)
        parts.port  # noqa: B018  (raises on a bad port)
    except ValueError:
        return False
    name = (parts.hostname or "").lower()
    if not name or parts.username is not None or parts.path or parts.query or parts.fragment:
        return False
    bound = settings.host.strip("[]").lower()
    if name in {bound, *(h.strip("[]").lower() for h in settings.allowed_hosts)} or is_loopback(name):
        return True
    if bound in WILDCARD_HOSTS:
        try:
            ipaddress.ip_address(name)
            return True
        except ValueError:
            return False
    return False


def origin_allowed(conn: HTTPConnection, settings: Settings) -> bool:
    """A browser's websocket must come from the page we served (cross-site hijacking).

    No Origin header means a non-browser client, which the token protects. With Origin, its
    host:port must equal the Host the request was sent to, and on a loopback bind that host must
    be a loopback name too, so a DNS-rebinding page cannot pose as us.
    """
    origin = conn.headers.get("origin")
    if origin is None:
        return True
    host = conn.headers.get("host", "")
    try:
        o = urlsplit(origin)
    except ValueError:
        return False
    if o.scheme not in ("http", "https") or o.netloc.lower() != host.lower():
        return False
    name = (o.hostname or "").lower()
    if name in {h.lower() for h in settings.allowed_hosts}:
        return True
    return is_loopback(name) if settings.loopback else True
