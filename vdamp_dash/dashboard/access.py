"""Who may open the dashboard: the check of each HTTP request and WebSocket handshake (no I/O).

A page on another site can open a WebSocket to any address the browser reaches, the dashboard's
``127.0.0.1:8080`` included: browsers do not apply the same-origin policy to WebSockets, they
only send the page's ``Origin``. Through that socket the page could move the sliders, press
Record and upload files. :class:`Access` refuses such a handshake (HTTP 403):

* **Origin.** A handshake that carries an ``Origin`` (every browser's does) is let in when the
  Origin is the dashboard's own address, ``http://`` or ``https://`` followed by the request's
  ``Host``, or one of ``allowed_origins`` (``--allow-origin``, for a reverse proxy that changes
  the Host). A dashboard without a token (bound to loopback) also wants that Host to be a
  loopback name (``localhost``, ``127.x.y.z``, ``[::1]``): otherwise a site whose name is made
  to resolve to 127.0.0.1 (DNS rebinding) would be its "own address". A handshake without an
  Origin comes from a program, not from a page, and is let in (with the token, if one is set).
* **Token.** With a ``token`` (always when bound to a non-loopback address), every request
  needs it, as Jupyter's do: the URL printed at start carries it (``/?token=...``); the page's
  answer sets it as a cookie (``HttpOnly; SameSite=Strict``), which the browser sends with the
  page's WebSocket handshake (viser's client opens ``ws://`` on the page's address, without the
  query). A request with neither the query nor the cookie is refused.

:meth:`Access.check` is the whole rule; ``viser_guard`` puts it in front of viser's server.
"""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import secrets
from collections.abc import Mapping
from dataclasses import dataclass, field
from http.cookies import CookieError, SimpleCookie
from urllib.parse import parse_qs, urlsplit

#: the query parameter of the printed URL that carries the token
TOKEN_PARAM = "token"
#: a token given with ``--token`` has at least this many characters
MIN_TOKEN_CHARS = 16


def new_token() -> str:
    """A random token (32 bytes of ``secrets``, URL-safe text)."""
    return secrets.token_urlsafe(32)


def is_loopback_host(host: str) -> bool:
    """Whether ``host`` (an address to bind or a name from a ``Host`` header, brackets
    allowed) is this machine only: ``localhost`` or a loopback IP."""
    name = host.strip().strip("[]").lower()
    if name == "localhost" or name.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


def check_origin(origin: str) -> str:
    """``origin`` as an Origin header holds it (``scheme://host[:port]``, lower case, no path),
    or ValueError naming what is wrong."""
    parts = urlsplit(origin.strip())
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise ValueError(f"{origin!r} is not an origin such as https://dash.example.org")
    if parts.path not in ("", "/") or parts.query or parts.fragment or parts.username:
        raise ValueError(f"{origin!r}: an origin is scheme://host[:port], without a path")
    return f"{parts.scheme}://{parts.netloc.lower()}"


def check_token(token: str) -> str:
    """``token`` if it can be one (at least :data:`MIN_TOKEN_CHARS` characters, letters, digits
    and ``-_.~`` only, so that it goes in a URL and a cookie as it is), or ValueError."""
    allowed = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_.~")
    if len(token) < MIN_TOKEN_CHARS or not set(token) <= allowed:
        raise ValueError(
            f"a token has at least {MIN_TOKEN_CHARS} characters, letters, digits and -_.~ only "
            f"(got {len(token)} characters)"
        )
    return token


@dataclass(frozen=True)
class Verdict:
    """What to do with a request: let it through (``status`` None, with a cookie to set, maybe)
    or answer ``status`` with ``reason``."""

    status: int | None = None
    reason: str = ""
    set_cookie: str | None = None

    @property
    def allowed(self) -> bool:
        return self.status is None


@dataclass(frozen=True)
class Access:
    """The dashboard's access rule (see the module's docstring).

    Parameters
    ----------
    token : str, optional
        Every request must carry it (query ``?token=`` or the cookie the page's answer sets).
    allowed_origins : frozenset of str
        Origins let in besides the dashboard's own address (as :func:`check_origin` gives them).
    """

    token: str | None = None
    allowed_origins: frozenset[str] = field(default_factory=frozenset)

    def __post_init__(self) -> None:
        if self.token is not None:
            check_token(self.token)
        object.__setattr__(
            self, "allowed_origins", frozenset(check_origin(o) for o in self.allowed_origins)
        )

    @property
    def cookie_name(self) -> str:
        """The cookie that holds the token: named after the token, so that two dashboards of
        one host (cookies do not tell ports apart) do not overwrite each other's."""
        assert self.token is not None
        return "vdamp-token-" + hashlib.sha256(self.token.encode()).hexdigest()[:12]

    def _has_token(self, path: str, headers: Mapping[str, str]) -> tuple[bool, bool]:
        """(whether the request carries the token, whether it came in the query)."""
        assert self.token is not None
        for given in parse_qs(urlsplit(path).query).get(TOKEN_PARAM, []):
            if hmac.compare_digest(given.encode(), self.token.encode()):
                return True, True
        cookies: SimpleCookie = SimpleCookie()
        try:
            cookies.load(headers.get("Cookie", "") or "")
        except CookieError:
            return False, False
        morsel = cookies.get(self.cookie_name)
        if morsel is not None and hmac.compare_digest(morsel.value.encode(), self.token.encode()):
            return True, False
        return False, False

    def check(self, path: str, headers: Mapping[str, str], websocket: bool) -> Verdict:
        """The verdict on a request for ``path`` (with its query) with ``headers`` (looked up
        case-insensitively by the caller's mapping), a WebSocket handshake or not."""
        if websocket:
            refused = self._origin_refusal(headers)
            if refused is not None:
                return Verdict(403, refused)
        if self.token is None:
            return Verdict()
        ok, in_query = self._has_token(path, headers)
        if not ok:
            return Verdict(
                403,
                "this dashboard needs its token: open the URL it printed at start "
                f"(.../?{TOKEN_PARAM}=...)",
            )
        if in_query and not websocket:
            return Verdict(
                set_cookie=f"{self.cookie_name}={self.token}; Path=/; HttpOnly; SameSite=Strict"
            )
        return Verdict()

    def _origin_refusal(self, headers: Mapping[str, str]) -> str | None:
        origin = headers.get("Origin")
        if origin is None:
            return None  # a program, not a page of some site
        try:
            origin = check_origin(origin)
        except ValueError:
            return f"Origin {origin[:100]!r} is not an origin"
        if origin in self.allowed_origins:
            return None
        host = (headers.get("Host") or "").strip().lower()
        own = host and origin in (f"http://{host}", f"https://{host}")
        if own and (self.token is not None or is_loopback_host(urlsplit(origin).hostname or "")):
            return None
        return (
            f"Origin {origin} is not this dashboard's address (Host {host or 'missing'}); "
            f"a page of another site may not open it (start it with --allow-origin {origin} "
            "to let that origin in)"
        )
