"""The cloud's end of the link (``channel.py`` is the site's): it listens for the sites it knows,
checks each one's certificate, hello and every report, and hands them to the cloud's service,
whose moves it sends back. Every refusal is logged and kept, with its reason."""

from __future__ import annotations

import logging
import ssl
import threading
from typing import Protocol

from websockets.exceptions import ConnectionClosed
from websockets.sync.server import Server, ServerConnection, serve

from cloudapc.link.certs import Identity, cloud_context, peer_name, tls_refusal
from cloudapc.link.channel import MAX_MESSAGE, Refusals, log
from cloudapc.link.messages import Hello, Move, Numbering, Refused, Report, Welcome, parse
from cloudapc.records import CloudMove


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
                said = tls_refusal(str(reason), "the cloud", f"the site at {who}"
                                   if who != "a peer" else "a site")
                refused.refuse(who, f"TLS handshake failed: {said or reason}")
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
