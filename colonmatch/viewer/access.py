"""Who may open the viewer's WebSocket: pages from its own origin, listed origins, a token.

viser serves its web client and its WebSocket on one port, and every byte of a result (the
mesh, σ, the frame images) goes over the WebSocket. Browsers let any page open a WebSocket
to 127.0.0.1, so without a check a page on any site the user visits could download the
result. Browsers always send ``Origin`` with a WebSocket handshake (RFC 6455 §4.1, and a page
cannot forge it), so the check is on that header:

- allowed: ``http://127.0.0.1:PORT``, ``http://localhost:PORT``, ``http://[::1]:PORT`` and
  ``http://HOST:PORT`` for the ``--host`` given, PORT being the port the connection came in
  on; and the origins listed with ``--allow-origin`` (an SSH tunnel, a proxy);
- no ``Origin`` at all: allowed. Only non-browser clients (scripts, the tests) omit it, and
  those can send any Origin they like, so refusing them would protect nothing; what keeps
  other programs and machines out is the 127.0.0.1 default and, where that is not enough,
  the token;
- token (optional, as Jupyter's): the WebSocket URL must carry ``?token=...``. viser's client
  connects to the page's own address without its query, but takes the WebSocket URL from a
  ``?websocket=`` parameter, so the printed URL carries the token there (:func:`page_url`).

The check runs in the opening handshake, before viser sees the connection: a refused client
gets ``403`` and not one byte of the scene. viser 1.1.1 has no hook for it, so
:func:`guarded_server` wraps the ``websockets`` ``serve`` that viser's server thread calls
(see there) and refuses to return a server that did not go through the wrapper.
"""

from __future__ import annotations

import dataclasses
import http
import logging
import secrets
import threading
from urllib.parse import parse_qs, urlsplit

from colonmatch.errors import InputError

__all__ = ["AccessPolicy", "check_host", "guarded_server", "new_token", "normalise_origin",
           "page_url"]

_log = logging.getLogger(__name__)
_LOOPBACK = ("127.0.0.1", "localhost", "::1")
_ANY_INTERFACE = ("", "0.0.0.0", "::")


@dataclasses.dataclass(frozen=True)
class AccessPolicy:
    """Which WebSocket handshakes the viewer accepts.

    Attributes:
        host: the interface the viewer listens on (its page is served under that name too).
        allow_origins: further origins, normalised (``scheme://host:port``).
        token: the secret the WebSocket URL must carry as ``?token=``, or None.
    """

    host: str = "127.0.0.1"
    allow_origins: tuple[str, ...] = ()
    token: str | None = None

    @classmethod
    def make(cls, host: str, allow_origins=(), token: str | None = None) -> AccessPolicy:
        """Normalise ``allow_origins``; InputError naming the bad one."""
        return cls(host, tuple(normalise_origin(o) for o in allow_origins), token)

    def own_origins(self, port: int) -> tuple[str, ...]:
        """The origins of the viewer's own page served on ``port``."""
        hosts = list(_LOOPBACK)
        if self.host not in _ANY_INTERFACE and self.host.lower() not in hosts:
            hosts.append(self.host.lower())
        return tuple(f"http://{_bracket(h)}:{port}" for h in hosts)

    def refusal(self, origins: list[str], path: str, port: int) -> str | None:
        """Why the handshake with these ``Origin`` headers and request ``path`` is refused
        (None: accepted); ``port``: the port the connection came in on."""
        if len(origins) > 1:
            return "more than one Origin header"
        if origins:
            try:
                origin = normalise_origin(origins[0])
            except InputError:
                origin = None
            if origin is None or origin not in self.own_origins(port) + self.allow_origins:
                return (f"Origin {origins[0]!r} is not this viewer's page; "
                        "`colonmatch view --allow-origin URL` allows another")
        if self.token is not None:
            given = parse_qs(urlsplit(path).query).get("token", [""])[0]
            if not secrets.compare_digest(given.encode(), self.token.encode()):
                return "no valid token: open the URL `colonmatch view --token` printed"
        return None


def normalise_origin(url: str) -> str:
    """``scheme://host:port`` of ``url``, lower case, the default port written out.

    Raises:
        InputError: not an http(s) origin (a path, query or user name is not one).
    """
    try:
        u = urlsplit(url.strip())
        port = u.port
    except ValueError:
        raise InputError("--allow-origin", f"{url!r} is not a URL like http://host:port") from None
    if u.scheme.lower() not in ("http", "https") or not u.hostname or u.username is not None \
            or u.path not in ("", "/") or u.query or u.fragment:
        raise InputError("--allow-origin", f"{url!r} is not an origin: give scheme://host[:port] "
                         "(http or https, no path), as the browser's address bar shows it")
    scheme = u.scheme.lower()
    port = port if port is not None else (443 if scheme == "https" else 80)
    return f"{scheme}://{_bracket(u.hostname)}:{port}"


def page_url(host: str, port: int, token: str | None = None) -> str:
    """The address to open: the page, and with a token the WebSocket URL that carries it."""
    h = _bracket("127.0.0.1" if host in _ANY_INTERFACE else host)
    url = f"http://{h}:{port}"
    return url if token is None else f"{url}/?websocket=ws://{h}:{port}/?token={token}"


def check_host(host: str, *, source: str = "--host", timeout_s: float = 5.0) -> None:
    """Raise :class:`InputError` naming ``source`` unless ``host`` resolves (within
    ``timeout_s``) to an address of this machine that a socket can listen on. viser's server
    thread would otherwise die on it while the caller waits for a server that never comes."""
    import socket

    found: dict = {}

    def resolve():
        try:
            found["infos"] = socket.getaddrinfo(host or None, 0, type=socket.SOCK_STREAM,
                                                flags=socket.AI_PASSIVE)
        except (OSError, UnicodeError, ValueError) as exc:     # gaierror, a NUL, a long label
            found["error"] = exc

    worker = threading.Thread(target=resolve, daemon=True)
    worker.start()
    worker.join(timeout_s)
    shown = repr(host[:80] + ("…" if len(host) > 80 else ""))
    hint = "give an address of this machine: 127.0.0.1 (default), 0.0.0.0 (every interface)"
    if worker.is_alive():
        raise InputError(source, f"{shown}: no answer from the name service in {timeout_s:g} s; {hint}")
    if "error" in found:
        exc = found["error"]
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise InputError(source, f"{shown} is not an address nor a known host name ({why}); {hint}")
    family, kind, proto, _, address = found["infos"][0]
    try:
        with socket.socket(family, kind, proto) as s:
            s.bind(address)
    except OSError as exc:
        raise InputError(source, f"{shown} is not an address of this machine "
                         f"({exc.strerror or exc}); {hint}") from None


def new_token() -> str:
    """A fresh secret for ``--token`` (URL-safe: it rides unescaped in the page's query)."""
    return secrets.token_urlsafe(24)


def _bracket(host: str) -> str:
    return f"[{host}]" if ":" in host else host


# ----- the hook into viser -----

_lock = threading.Lock()
_original_serve = None


@dataclasses.dataclass
class _Pending:
    """The policy for the ViserServer being built, and whether viser's serve call took it."""

    policy: AccessPolicy
    used: bool = False


_pending: _Pending | None = None


def guarded_server(policy: AccessPolicy, **viser_kwargs):
    """A ``viser.ViserServer(**viser_kwargs)`` whose WebSocket handshakes pass ``policy``.

    viser 1.1.1's ``WebsockServer._background_worker`` calls
    ``websockets.asyncio.server.serve(ws_handler, ..., process_request=viser_http_server)``
    on its own thread while ``ViserServer.__init__`` waits for it, and offers no hook. The
    wrapper installed here (once, on ``websockets.asyncio.server.serve``) puts the check in
    front of viser's ``process_request`` for that one call, and passes every other call
    through unchanged. If viser stops making that call (an upgrade), nothing takes the
    policy and this raises instead of serving unguarded (tests/test_viewer_security.py).

    Raises:
        RuntimeError: viser did not start its WebSocket server through the wrapper.
    """
    global _pending
    import viser

    with _lock:
        _install()
        pending = _pending = _Pending(policy)
        try:
            server = viser.ViserServer(**viser_kwargs)
        finally:
            _pending = None
    if not pending.used:
        server.stop()
        raise RuntimeError(f"viser {viser.__version__} did not start its WebSocket server through "
                           "websockets.asyncio.server.serve as viser 1.1.1 does: the origin check "
                           "cannot be installed (viewer/access.py); not serving")
    return server


def _install() -> None:
    """Wrap ``websockets.asyncio.server.serve``, once."""
    global _original_serve
    import websockets.asyncio.server as ws_server

    if ws_server.serve is not _serve:
        _original_serve, ws_server.serve = ws_server.serve, _serve


def _serve(handler, *args, process_request=None, **kwargs):
    """``websockets.asyncio.server.serve`` with the pending policy's check, for viser's call."""
    pending = _pending
    if pending is not None and getattr(handler, "__module__", None) == "viser.infra._infra":
        pending.used = True
        process_request = _checked(pending.policy, process_request)
    return _original_serve(handler, *args, process_request=process_request, **kwargs)


def _checked(policy: AccessPolicy, inner):
    def process_request(connection, request):
        if "websocket" in " ".join(request.headers.get_all("Upgrade")).lower():
            why = policy.refusal(request.headers.get_all("Origin"), request.path,
                                 connection.local_address[1])
            if why is not None:
                _log.warning("viewer: refused a connection: %s", why)
                return connection.respond(http.HTTPStatus.FORBIDDEN, f"{why}\n")
        return None if inner is None else inner(connection, request)

    return process_request


def wait_until_interrupted(stop) -> None:
    """Serve until Ctrl-C, then call ``stop()`` (however the wait ends)."""
    import contextlib
    import time

    try:
        with contextlib.suppress(KeyboardInterrupt):
            while True:
                time.sleep(1.0)
    finally:
        stop()
