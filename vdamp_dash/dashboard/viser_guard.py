"""The dashboard's :class:`~vdamp_dash.dashboard.access.Access` rule, put in front of viser's
server, and viser's share-URL handler left out.

viser (1.1) serves its page and its WebSocket from one ``websockets.asyncio.server.serve`` call
inside ``WebsockServer._background_worker``, with a ``process_request`` hook that serves the
page's files and lets every handshake through, from any Origin and without a credential. It
also registers a handler of the client's ``ShareUrlRequest``, which opens a public tunnel to
the server (the share button is hidden on our page, but any client can send the message).

:func:`install` (once per process) changes, for every server made inside :func:`guarding`:

* the ``serve`` that viser's module calls: the same function, its ``process_request`` hook
  asking :meth:`Access.check` first, answering a refusal itself (HTTP 403 and the reason as
  text) and adding the token's cookie to a page it lets through;
* ``register_handler``: the share-URL messages (``ShareUrlRequest``, ``ShareUrlDisconnect``)
  get no handler, so no client can open a tunnel.

A server made outside :func:`guarding` is viser's as it was. If viser's layout is not the one
known, :func:`install` raises: the dashboard must not serve without its check.
"""

from __future__ import annotations

import contextlib
import contextvars
import http
import inspect
import logging
import threading
from collections.abc import Iterator
from typing import Any

from vdamp_dash.dashboard.access import Access

log = logging.getLogger("vdamp.dash")

#: viser's messages whose handlers are not registered on a guarded server
UNREGISTERED = ("ShareUrlRequest", "ShareUrlDisconnect")

_pending: contextvars.ContextVar[Access | None] = contextvars.ContextVar(
    "vdamp_access", default=None
)
_local = threading.local()  # .access: the rule of the server whose thread this is
_installed = False


@contextlib.contextmanager
def guarding(access: Access) -> Iterator[None]:
    """Servers made (``viser.ViserServer(...)``) in this block check requests with ``access``."""
    install()
    reset = _pending.set(access)
    try:
        yield
    finally:
        _pending.reset(reset)


def _guarded_hook(access: Access, inner: Any) -> Any:
    """viser's ``process_request`` hook ``inner`` (or None) behind ``access``."""

    async def process_request(connection: Any, request: Any) -> Any:
        websocket = (request.headers.get("Upgrade") or "").lower() == "websocket"
        try:
            verdict = access.check(request.path, request.headers, websocket)
        except Exception as exc:  # e.g. two Origin headers: websockets' MultipleValuesError
            return connection.respond(http.HTTPStatus.BAD_REQUEST, f"bad request: {exc}\n")
        if not verdict.allowed:
            log.warning("refused a %s: %s", "WebSocket" if websocket else "request", verdict.reason)
            return connection.respond(verdict.status, verdict.reason + "\n")
        response = None if inner is None else inner(connection, request)
        if inspect.isawaitable(response):
            response = await response
        if response is not None and verdict.set_cookie is not None:
            response.headers["Set-Cookie"] = verdict.set_cookie
        return response

    return process_request


class _Module:
    """A stand-in for a module inside viser's ``_infra``: the module's attributes, some
    replaced."""

    def __init__(self, real: Any, **replaced: Any) -> None:
        self._real = real
        self.__dict__.update(replaced)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


def install() -> None:
    """Put the check in viser's server (once per process); RuntimeError if viser's layout is not
    the one known."""
    global _installed
    if _installed:
        return
    import viser.infra
    import websockets
    import websockets.asyncio.server
    from viser.infra import _infra

    base = getattr(viser.infra, "WebsockServer", None)
    known = (
        base is not None
        and getattr(_infra, "websockets", None) is websockets
        and all(hasattr(base, m) for m in ("_background_worker", "register_handler"))
    )
    if not known:
        raise RuntimeError(
            f"viser {viser.__version__}: its server is not the one known; the dashboard's "
            "access check cannot be put in front of it"
        )
    real_serve = websockets.asyncio.server.serve

    def serve(*args: Any, **kwargs: Any) -> Any:
        access = getattr(_local, "access", None)
        if access is not None:
            kwargs["process_request"] = _guarded_hook(access, kwargs.get("process_request"))
        return real_serve(*args, **kwargs)

    class WebsockServer(base):  # type: ignore[misc, valid-type]
        __doc__ = f"viser's WebsockServer, with the dashboard's access check ({__name__})."

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            self.vdamp_access = _pending.get()
            super().__init__(*args, **kwargs)

        def _background_worker(self, *args: Any, **kwargs: Any) -> Any:
            _local.access = self.vdamp_access  # the thread serve() is called on
            return super()._background_worker(*args, **kwargs)

        def register_handler(self, message_cls: Any, callback: Any) -> None:
            if self.vdamp_access is not None and message_cls.__name__ in UNREGISTERED:
                return
            super().register_handler(message_cls, callback)

    server_module = _Module(websockets.asyncio.server, serve=serve)
    _infra.websockets = _Module(
        websockets, asyncio=_Module(websockets.asyncio, server=server_module)
    )
    viser.infra.WebsockServer = WebsockServer
    _installed = True
