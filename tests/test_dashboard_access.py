"""Who may open the dashboard (vdamp_dash.dashboard.access, viser_guard): the rule on its own,
then on a real dashboard, with a real WebSocket client and a real headless Chromium."""

from __future__ import annotations

import urllib.error
import urllib.request

import pytest
import viser
import websockets
import websockets.sync.client
import zenoh

from tests.conftest import open_page, wait_until
from vdamp_dash.dashboard.access import Access, check_origin, check_token, is_loopback_host
from vdamp_dash.dashboard.app import Dashboard
from vdamp_dash.live.zenoh_conf import free_tcp_port
from vdamp_dash.zenoh_conf import free_tcp_endpoint, test_config

TOKEN = "t0ken-for-the-tests-only"


def ws(origin: str | None, host: str) -> dict[str, str]:
    headers = {"Host": host, "Upgrade": "websocket"}
    if origin is not None:
        headers["Origin"] = origin
    return headers


# ------------------------------------------------------------------------------ the rule
def test_a_page_of_another_site_is_refused_and_the_dashboards_own_is_let_in():
    a = Access()
    refused = a.check("/", ws("http://evil.example", "127.0.0.1:8080"), websocket=True)
    assert refused.status == 403 and "http://evil.example" in refused.reason
    assert "--allow-origin" in refused.reason
    for host in ("127.0.0.1:8080", "localhost:8080", "[::1]:8080"):
        assert a.check("/", ws(f"http://{host}", host), websocket=True).allowed, host
    assert a.check("/", ws(None, "127.0.0.1:8080"), websocket=True).allowed  # a program


def test_a_rebound_name_is_not_the_dashboards_address_without_a_token():
    # evil.example made to resolve to 127.0.0.1: Origin and Host agree, but name no loopback
    verdict = Access().check("/", ws("http://evil.example:8080", "evil.example:8080"), True)
    assert verdict.status == 403


def test_an_allowed_origin_is_let_in_whatever_the_host():
    a = Access(allowed_origins=frozenset({"https://Dash.Example.org"}))
    assert a.check("/", ws("https://dash.example.org", "127.0.0.1:8080"), True).allowed
    assert a.check("/", ws("https://other.example.org", "127.0.0.1:8080"), True).status == 403


def test_with_a_token_every_request_needs_it_and_the_page_sets_its_cookie():
    a = Access(token=TOKEN)
    host = "192.168.1.5:8080"
    own = f"http://{host}"
    assert a.check("/", {"Host": host}, websocket=False).status == 403
    assert a.check("/", ws(own, host), websocket=True).status == 403
    assert a.check("/?token=wrong-token-of-16+", {"Host": host}, False).status == 403
    page = a.check(f"/?token={TOKEN}", {"Host": host}, websocket=False)
    assert page.allowed and page.set_cookie is not None
    cookie = page.set_cookie.split(";")[0]
    assert "HttpOnly" in page.set_cookie and "SameSite=Strict" in page.set_cookie
    assert a.check("/", {**ws(own, host), "Cookie": cookie}, websocket=True).allowed
    # the cookie does not let a foreign page in
    foreign = {**ws("http://evil.example", host), "Cookie": cookie}
    assert a.check("/", foreign, websocket=True).status == 403
    # another dashboard's cookie (same host, another token) is not this one's
    other = Access(token="another-token-0123456789")
    assert other.cookie_name != a.cookie_name


def test_origins_tokens_and_hosts_are_checked():
    assert check_origin("HTTPS://Dash.Example.org:8443") == "https://dash.example.org:8443"
    for bad in ("dash.example.org", "ftp://x", "https://x/path", "https://"):
        with pytest.raises(ValueError):
            check_origin(bad)
    with pytest.raises(ValueError, match="at least 16"):
        check_token("short")
    with pytest.raises(ValueError):
        check_token("a token with spaces in it")
    assert is_loopback_host("127.0.0.2") and is_loopback_host("[::1]")
    assert not is_loopback_host("0.0.0.0") and not is_loopback_host("192.168.1.5")


# ------------------------------------------------------------------ on a real dashboard
def handshake(port: int, origin: str | None, cookie: str | None = None) -> int:
    """The HTTP status of a WebSocket handshake with viser's subprotocol (101 when open)."""

    headers = {"Cookie": cookie} if cookie else None
    try:
        with websockets.sync.client.connect(
            f"ws://127.0.0.1:{port}",
            origin=origin,
            additional_headers=headers,
            subprotocols=[f"viser-v{viser.__version__}"],
            open_timeout=30,
        ):
            return 101
    except websockets.exceptions.InvalidStatus as exc:
        return exc.response.status_code


@pytest.fixture
def session():
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as s:
        yield s


def test_a_foreign_origin_is_refused_by_a_loopback_dashboard(session):
    dash = Dashboard(session, port=0, recordings=None)
    try:
        port = dash.server.get_port()
        assert dash.url == f"http://127.0.0.1:{port}"  # no token on loopback
        assert handshake(port, "http://evil.example") == 403
        assert handshake(port, f"http://127.0.0.1:{port}") == 101
        assert handshake(port, None) == 101
        handlers = dash.server._websock_server._incoming_handlers
        assert not {t.__name__ for t in handlers} & {"ShareUrlRequest", "ShareUrlDisconnect"}
        assert handlers  # (the GUI's own handlers are there)
    finally:
        dash.close()


def test_an_allowed_origin_is_let_in(session):
    dash = Dashboard(session, port=0, recordings=None, allow_origins=("https://dash.example.org",))
    try:
        port = dash.server.get_port()
        assert handshake(port, "https://dash.example.org") == 101
        assert handshake(port, "https://other.example.org") == 403
    finally:
        dash.close()


@pytest.mark.browser
def test_on_every_interface_only_the_token_url_opens_the_page(session, browser):
    port = free_tcp_port("0.0.0.0")
    dash = Dashboard(session, host="0.0.0.0", port=port, recordings=None).start()
    try:
        token = dash.access.token
        assert token and dash.url == f"http://127.0.0.1:{port}/?token={token}"
        own = f"http://127.0.0.1:{port}"
        # without the token: the page and the handshake are refused
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(own + "/", timeout=30)
        assert err.value.code == 403 and "token" in err.value.read().decode()
        assert handshake(port, own) == 403
        assert handshake(port, None) == 403
        # the printed URL opens it in a browser: the GUI arrives through the WebSocket
        page = open_page(browser, dash.url)
        try:
            page.get_by_text("Recording and replay").first.wait_for(state="visible")
            wait_until(lambda: dash.server.get_clients(), 30, what="the tab connected")
            cookies = {c["name"]: c["value"] for c in page.context.cookies()}
            assert cookies.get(dash.access.cookie_name) == token
            cookie = f"{dash.access.cookie_name}={token}"
            assert handshake(port, own, cookie) == 101
            assert handshake(port, "http://evil.example", cookie) == 403
        finally:
            page.close()
        # a fresh tab without the token gets the refusal, not the page
        bare = browser.new_page()
        try:
            response = bare.goto(own + "/")
            assert response is not None and response.status == 403
            assert bare.get_by_text("Recording and replay").count() == 0
        finally:
            bare.close()
    finally:
        dash.close()


def test_the_flags_are_checked_with_a_message_that_names_them():
    import argparse

    from vdamp_dash.dashboard.app import add_web_arguments, check_web_arguments
    from vdamp_dash.errors import CliError

    parser = argparse.ArgumentParser()
    add_web_arguments(parser)
    args = parser.parse_args(["--allow-origin", "https://a.example", "--allow-origin", "b.example"])
    with pytest.raises(CliError, match="--allow-origin 'b.example' is not an origin"):
        check_web_arguments(args)
    args = parser.parse_args(["--token", "short"])
    with pytest.raises(CliError, match="--token: a token has at least 16 characters"):
        check_web_arguments(args)
    args = parser.parse_args(["--token", TOKEN, "--allow-origin", "https://a.example"])
    check_web_arguments(args)
    assert args.allow_origin == ["https://a.example"] and args.token == TOKEN


def test_behind_a_tls_proxy_as_docs_security_dashboard_says():
    proxied = ws("https://dash.example.org", "dash.example.org")  # nginx's Host $host
    rewritten = ws("https://dash.example.org", "127.0.0.1:8080")  # a proxy that rewrites Host
    assert Access().check("/", proxied, True).status == 403  # not loopback, no token
    allowed = Access(allowed_origins=frozenset({"https://dash.example.org"}))
    assert allowed.check("/", proxied, True).allowed
    assert allowed.check("/", rewritten, True).allowed
    with_token = Access(token=TOKEN)
    cookie = {"Cookie": f"{with_token.cookie_name}={TOKEN}"}
    assert with_token.check("/", {**proxied, **cookie}, True).allowed  # Origin is its own address
    assert with_token.check("/", {**rewritten, **cookie}, True).status == 403
