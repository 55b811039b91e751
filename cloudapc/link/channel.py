"""The link between a site and the cloud: one outbound WebSocket connection from the site,
over TLS 1.3 with both sides' certificates checked (docs/deployment.md).

The site dials out (:class:`SiteLink`); plants do not accept connections from outside. The
cloud listens (:class:`CloudListener`) and answers each of a known site's reports with a move.
Every refusal is logged on the ``cloudapc.link`` logger with its reason and kept in
``refused``: a site the cloud does not know, a certificate the operator's authority did not
sign (the TLS handshake fails), garbage, a message out of sequence (replayed), a move for
another sample. On the site, a refused or late move is no move: the site's local PI keeps the
plant for that sample.

Library: ``websockets`` (its synchronous client and server): WebSocket is how an edge device
commonly reaches a cloud service through firewalls and proxies (one outbound TLS connection on
443), with keepalive pings that find a dead link without any traffic of ours, and the library
is small, pure Python and well kept.
"""

from __future__ import annotations

import logging
import ssl
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from pydantic import ValidationError
from websockets.exceptions import ConnectionClosed, InvalidHandshake
from websockets.sync.client import ClientConnection, connect
from websockets.sync.server import Server, ServerConnection, serve

from cloudapc.link.certs import Identity, cloud_context, peer_name, site_context, site_name
from cloudapc.link.messages import Hello, Move, Numbering, Refused, Report, parse

log = logging.getLogger("cloudapc.link")

#: the longest message either side accepts (a report of a large plant is a few kB)
MAX_MESSAGE = 64 * 1024


class LinkDown(RuntimeError):
    """The link is not up: the site keeps the plant under its local PI and dials again."""


@dataclass
class Refusals:
    """Every refusal on one side of the link, with its reason, in order."""

    reasons: list[str] = field(default_factory=list)

    def refuse(self, who: str, why: str) -> None:
        text = f"{who}: refused: {why}"
        log.warning(text)
        self.reasons.append(text)


class SiteLink:
    """A site's link to the cloud at ``url`` (``wss://host:port``), as site ``site`` with the
    keys ``me``."""

    def __init__(self, url: str, me: Identity, site: str, scenario: str,
                 open_timeout_s: float = 10.0) -> None:
        self.url, self.me, self.site, self.scenario = url, me, site, scenario
        self.open_timeout_s = open_timeout_s
        self.conn: ClientConnection | None = None
        self.seq = Numbering()
        self.refused = Refusals()

    @property
    def up(self) -> bool:
        return self.conn is not None

    def dial(self, k: int) -> None:
        """Connect and say hello, the next report being for sample ``k``; LinkDown if the
        cloud cannot be reached or refuses this site."""
        site_name(self.site)  # a name a certificate can carry
        self.close()  # a new connection replaces the old one
        if not self.url.startswith("wss://"):
            raise LinkDown(f"cloud address {self.url}: the link is TLS only (wss://host:port)")
        try:
            conn = connect(self.url, ssl=site_context(self.me), open_timeout=self.open_timeout_s,
                           max_size=MAX_MESSAGE, compression=None, proxy=None,
                           legacy=True)  # the site redials by itself, with its own pace
        except (OSError, InvalidHandshake, TimeoutError, ConnectionClosed, ValueError) as exc:
            raise LinkDown(f"cannot reach the cloud at {self.url}: {exc}") from None
        self.seq = Numbering()
        try:
            conn.send(Hello(site=self.site, scenario=self.scenario, k=k).model_dump_json())
        except ConnectionClosed as exc:
            raise LinkDown(f"the cloud at {self.url} closed the link: {exc}") from None
        self.conn = conn

    def exchange(self, k: int, y: tuple[float, ...], faulty: tuple[str, ...],
                 u_prev: tuple[float, ...], d: tuple[float, ...] | None,
                 deadline_s: float) -> Move | None:
        """Report sample ``k`` and wait until ``deadline_s`` for the move for it; None when no
        acceptable move came (the reason logged); a late move for an earlier sample is
        dropped on the way. LinkDown when the link is lost."""
        conn = self.conn
        if conn is None:
            raise LinkDown("the link is not up")
        try:
            report = Report(seq=self.seq.next(), k=k, y=y, faulty=faulty, u_prev=u_prev, d=d)
        except ValidationError as exc:  # the site's own values: never sent, never waited for
            self.refused.refuse("site", f"its report of sample {k} is not sound: "
                                        f"{exc.errors()[0]['msg']}")
            return None
        end = time.monotonic() + deadline_s
        try:
            conn.send(report.model_dump_json())
            while True:
                left = end - time.monotonic()
                if left <= 0:
                    raise TimeoutError
                move = self._take(conn.recv(timeout=left), k)
                if move is not False:
                    return move
        except TimeoutError:
            self.refused.refuse("cloud", f"no move for sample {k} within {deadline_s:g} s")
            return None
        except ConnectionClosed as exc:
            self.conn = None
            raise LinkDown(f"the link to {self.url} was lost: {exc}") from None

    def _take(self, raw: str | bytes, k: int) -> Move | None | Literal[False]:
        """The move for ``k`` in ``raw``; None for one refused; False for a late one (for an
        earlier sample: dropped, and the wait goes on)."""
        try:
            msg = parse(raw)
            if not isinstance(msg, Move):
                raise Refused(f"a {msg.kind} message where a move was due")
            if msg.k < k:
                log.info("cloud: a late move for sample %d dropped at sample %d", msg.k, k)
                return False
            self.seq.accept(msg.seq)
            if msg.k != k:
                raise Refused(f"a move for sample {msg.k}, the site is at {k}")
        except Refused as exc:
            self.refused.refuse("cloud", str(exc))
            return None
        return msg

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None


def _logging_handshakes(ctx: ssl.SSLContext, refused: Refusals) -> ssl.SSLContext:
    """``ctx`` with every failed TLS handshake refused with its reason (a certificate the
    operator's authority did not sign, none at all, an old TLS): the server library drops
    those connections without a word."""
    class Socket(ssl.SSLSocket):
        def do_handshake(self, block: bool = False) -> None:
            try:
                super().do_handshake(block)
            except (ssl.SSLError, OSError) as exc:
                try:
                    who = str(self.getpeername()[0])
                except OSError:
                    who = "a peer"
                reason = getattr(exc, "reason", None) or str(exc) or type(exc).__name__
                refused.refuse(who, f"TLS handshake failed: {reason}")
                raise

    ctx.sslsocket_class = Socket
    return ctx


#: what the cloud answers a site's report with: the controller it wants and its move
Answer = Callable[[str, Report], tuple[str, tuple[float, ...] | None]]


class CloudListener:
    """The cloud's end: listens on ``host:port`` with the keys ``me`` for the ``sites`` it
    knows (by name), and answers each report with ``answer(site, report)``."""

    def __init__(self, host: str, port: int, me: Identity, sites: set[str],
                 answer: Answer) -> None:
        self.sites, self.answer = set(sites), answer
        self.refused = Refusals()
        self.connected: dict[str, ServerConnection] = {}
        self.lock = threading.Lock()
        self.server: Server = serve(self._handle, host, port,
                                    ssl=_logging_handshakes(cloud_context(me), self.refused),
                                    max_size=MAX_MESSAGE, compression=None,
                                    logger=logging.getLogger("cloudapc.link.server"))
        self.port = int(self.server.socket.getsockname()[1])
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True,
                                       name="cloudapc-link")

    def start(self) -> CloudListener:
        self.thread.start()
        return self

    def _handle(self, conn: ServerConnection) -> None:
        tls = conn.socket.getpeercert() if hasattr(conn.socket, "getpeercert") else None
        who = peer_name(tls)  # type: ignore[arg-type]
        name = who[len("site:"):] if who and who.startswith("site:") else None
        if name is None or name not in self.sites:
            self.refused.refuse(f"{conn.remote_address[0]}", f"unknown site {who!r}")
            conn.close(1008, "unknown site")
            return
        try:
            hello = parse(conn.recv(timeout=10))
            if not isinstance(hello, Hello) or hello.site != name:
                raise Refused(f"its hello does not name it: {hello!r:.200}")
        except (Refused, TimeoutError, ConnectionClosed) as exc:
            self.refused.refuse(f"site {name}", str(exc) or "no hello")
            conn.close(1008, "bad hello")
            return
        with self.lock:  # one connection a site: the newest (a site that restarted)
            old = self.connected.get(name)
            self.connected[name] = conn
        if old is not None:
            log.warning("site %s: a new connection replaces the one before", name)
            old.close(1008, "replaced by a new connection of this site")
        try:
            self._serve_site(conn, name, hello.k)
        finally:
            with self.lock:
                if self.connected.get(name) is conn:
                    del self.connected[name]

    def _serve_site(self, conn: ServerConnection, name: str, k: int) -> None:
        seq = Numbering()
        for raw in conn:
            try:
                msg = parse(raw)
                if not isinstance(msg, Report):
                    raise Refused(f"a {msg.kind} message where a report was due")
                if msg.k < k:
                    raise Refused(f"a report for sample {msg.k}, sample {k} was due (stale)")
                seq.accept(msg.seq)
                if msg.k > k:  # the site could not report some: it is where it says
                    log.warning("site %s: samples %d to %d not reported", name, k, msg.k - 1)
            except Refused as exc:
                self.refused.refuse(f"site {name}", str(exc))
                continue
            controller, u = self.answer(name, msg)
            conn.send(Move(seq=seq.next(), k=msg.k, controller=controller, u=u)
                      .model_dump_json())
            k = msg.k + 1

    def close(self) -> None:
        if self.thread.is_alive():
            self.server.shutdown()
            self.thread.join(timeout=10)
        else:
            self.server.socket.close()
