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
from dataclasses import dataclass, field
from typing import Literal, Protocol

from pydantic import ValidationError
from websockets.exceptions import ConnectionClosed, InvalidHandshake
from websockets.sync.client import ClientConnection, connect
from websockets.sync.server import Server, ServerConnection, serve

from cloudapc.link.certs import Identity, cloud_context, peer_name, site_context, site_name
from cloudapc.link.messages import Hello, Move, Numbering, Refused, Report, Welcome, parse
from cloudapc.records import CloudMove, SiteReport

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
                 open_timeout_s: float = 10.0, alone: str | None = None,
                 pace: Literal["stepped", "realtime"] = "stepped") -> None:
        self.url, self.me, self.site, self.scenario = url, me, site, scenario
        self.open_timeout_s, self.alone, self.pace = open_timeout_s, alone, pace
        self.conn: ClientConnection | None = None
        self.seq = Numbering()
        self.refused = Refusals()

    @property
    def up(self) -> bool:
        return self.conn is not None

    def dial(self, k: int) -> int:
        """Connect and say hello, the next report being for sample ``k``; the sample the cloud
        wants reported next (``k``, or an earlier one it missed). LinkDown if the cloud cannot
        be reached or refuses this site."""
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
            conn.send(Hello(site=self.site, scenario=self.scenario, k=k, alone=self.alone,
                            pace=self.pace).model_dump_json())
            welcome = parse(conn.recv(timeout=self.open_timeout_s))
            if not isinstance(welcome, Welcome) or welcome.k > k:
                raise Refused(f"a {welcome.kind} message where a welcome for sample {k} or "
                              f"before was due")
        except (ConnectionClosed, TimeoutError, Refused) as exc:
            conn.close()
            raise LinkDown(f"the cloud at {self.url} did not welcome this site: "
                           f"{exc or type(exc).__name__}") from None
        self.conn = conn
        return welcome.k

    def send(self, report: SiteReport) -> bool:
        """Send ``report`` without waiting for its move (a sample the cloud missed); False
        where the site's own values are not sound (refused here, never sent). LinkDown when the
        link is lost."""
        conn = self.conn
        if conn is None:
            raise LinkDown("the link is not up")
        try:
            message = Report.of(self.seq.next(), report)
        except ValidationError as exc:  # the site's own values: never sent, never waited for
            self.refused.refuse("site", f"its report of sample {report.k} is not sound: "
                                        f"{exc.errors()[0]['msg']}")
            return False
        try:
            conn.send(message.model_dump_json())
        except ConnectionClosed as exc:
            self.conn = None
            raise LinkDown(f"the link to {self.url} was lost: {exc}") from None
        return True

    def exchange(self, report: SiteReport, deadline_s: float) -> CloudMove | None:
        """Report sample ``k`` and wait until ``deadline_s`` for the move for it; None when no
        acceptable move came (the reason logged); a late move for an earlier sample is
        dropped on the way. LinkDown when the link is lost."""
        k = report.k
        end = time.monotonic() + deadline_s
        if not self.send(report):
            return None
        conn = self.conn
        assert conn is not None
        try:
            while True:
                left = end - time.monotonic()
                if left <= 0:
                    raise TimeoutError
                move = self._take(conn.recv(timeout=left), k)
                if move is not False:
                    return None if move is None else move.cloud_move()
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


class CloudService(Protocol):
    """What the cloud does with a known site's link (``cloudapc/runtime/serve.py``)."""

    def hello(self, site: str, hello: Hello) -> int:
        """Site ``site`` connected, about to report sample ``hello.k``: the sample it should
        report next (earlier ones the cloud missed, if it is still in their run). Raise
        Refused to turn it away."""
        ...

    def answer(self, site: str, report: Report) -> CloudMove | None:
        """The move for the site's report (None: no move, the site's local PI keeps the
        plant). Raise Refused for a report the cloud will not take."""
        ...

    def settle(self, site: str) -> None:
        """The move has gone out: the work that can wait for the next report (the ledger)."""
        ...


class CloudListener:
    """The cloud's end: listens on ``host:port`` with the keys ``me`` for the ``sites`` it
    knows (by name), and hands each known site's hello and reports to ``service``."""

    def __init__(self, host: str, port: int, me: Identity, sites: set[str],
                 service: CloudService) -> None:
        self.sites, self.service = set(sites), service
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
            with self.lock:  # one connection a site: the newest (a site that restarted)
                old = self.connected.get(name)
                self.connected[name] = conn
            if old is not None:
                log.warning("site %s: a new connection replaces the one before", name)
                old.close(1008, "replaced by a new connection of this site")
            k = self.service.hello(name, hello)
            conn.send(Welcome(k=k).model_dump_json())
        except (Refused, TimeoutError, ConnectionClosed) as exc:
            self.refused.refuse(f"site {name}", str(exc) or "no hello")
            conn.close(1008, "bad hello")
            return
        except Exception as exc:  # the cloud could not start its run: the site is told
            log.exception("site %s: its run could not start", name)
            self.refused.refuse(f"site {name}", f"its run could not start: {exc}"[:300])
            conn.close(1011, "the cloud could not start the run")
            return
        try:
            self._serve_site(conn, name, k)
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
                move = self.service.answer(name, msg)
            except Refused as exc:
                self.refused.refuse(f"site {name}", str(exc))
                continue
            if move is not None:
                try:
                    conn.send(Move(seq=seq.next(), k=msg.k, controller=move.controller,
                                   u=move.u, fallback=move.fallback).model_dump_json())
                except ConnectionClosed:  # the site is gone: it keeps its reports to resend
                    return
                finally:
                    self.service.settle(name)
            k = msg.k + 1

    def close(self) -> None:
        if self.thread.is_alive():
            self.server.shutdown()
            self.thread.join(timeout=10)
        else:
            self.server.socket.close()
