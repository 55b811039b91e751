"""The link between a site and the cloud: one outbound WebSocket connection from the site,
over TLS 1.3 with both sides' certificates checked (docs/deployment.md). This module is the
site's end and what both ends share; the cloud's end is ``listener.py``, which the site never
imports.

The site dials out (:class:`SiteLink`); plants do not accept connections from outside. The
cloud listens (``CloudListener``) and answers each of a known site's reports with a move.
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
from typing import Literal

from pydantic import ValidationError
from websockets.exceptions import ConnectionClosed, InvalidHandshake
from websockets.sync.client import ClientConnection, connect

from cloudapc.link.certs import Identity, site_context, site_name, tls_refusal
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
                 open_timeout_s: float = 20.0, alone: str | None = None,
                 pace: Literal["stepped", "realtime"] = "stepped") -> None:
        self.url, self.me, self.site, self.scenario = url, me, site, scenario
        self.open_timeout_s, self.alone, self.pace = open_timeout_s, alone, pace
        self.conn: ClientConnection | None = None
        self.seq = Numbering()
        self.refused = Refusals()
        self.lock = threading.Lock()  # over conn: a dial in the background may end any time
        self.dials = 0  # bumped by give_up: a dial whose ticket is older is not used

    @property
    def up(self) -> bool:
        return self.conn is not None

    def dial(self, k: int) -> int:
        """Connect and say hello, the next report being for sample ``k``; the sample the cloud
        wants reported next (``k``, or an earlier one it missed). The whole dial, the cloud's
        welcome included, takes at most ``open_timeout_s``. LinkDown if the cloud cannot be
        reached in that time or refuses this site, or if the dial was given up meanwhile
        (:meth:`give_up`: its connection is closed, never used)."""
        site_name(self.site)  # a name a certificate can carry
        with self.lock:
            self.close()  # a new connection replaces the old one
            ticket = self.dials
        if not self.url.startswith("wss://"):
            raise LinkDown(f"cloud address {self.url}: the link is TLS only (wss://host:port)")
        end = time.monotonic() + self.open_timeout_s
        try:
            conn = connect(self.url, ssl=site_context(self.me), open_timeout=self.open_timeout_s,
                           max_size=MAX_MESSAGE, compression=None, proxy=None,
                           legacy=True)  # the site redials by itself, with its own pace
        except (OSError, InvalidHandshake, TimeoutError, ConnectionClosed, ValueError) as exc:
            raise LinkDown(f"cannot reach the cloud at {self.url}: {self._why(exc)}") from None
        seq = Numbering()
        if ticket != self.dials:  # given up while it connected: no hello, no run started
            conn.close()
            raise LinkDown(f"a dial to {self.url} given up (it took over "
                           f"{self.open_timeout_s:g} s)")
        try:
            conn.send(Hello(site=self.site, scenario=self.scenario, k=k, alone=self.alone,
                            pace=self.pace).model_dump_json())
            welcome = parse(conn.recv(timeout=max(0.0, end - time.monotonic())))
            if not isinstance(welcome, Welcome) or welcome.k > k:
                raise Refused(f"a {welcome.kind} message where a welcome for sample {k} or "
                              f"before was due")
        except TimeoutError:
            conn.close()
            raise LinkDown(f"the cloud at {self.url} did not welcome this site within "
                           f"{self.open_timeout_s:g} s") from None
        except ConnectionClosed as exc:
            conn.close()
            said = exc.rcvd.reason if exc.rcvd is not None and exc.rcvd.reason else None
            raise LinkDown(f"the cloud at {self.url} turned site {self.site} away: {said}"
                           if said else f"the cloud at {self.url} did not welcome site "
                           f"{self.site}: {self._why(exc)}") from None
        except Refused as exc:
            conn.close()
            raise LinkDown(f"the cloud at {self.url} did not welcome site {self.site}: "
                           f"{exc}") from None
        with self.lock:
            if ticket != self.dials:  # given up while it dialled: another dial has the link
                conn.close()
                raise LinkDown(f"a dial to {self.url} given up (it took over "
                               f"{self.open_timeout_s:g} s)")
            self.conn, self.seq = conn, seq
        return welcome.k

    def _why(self, exc: BaseException) -> str:
        """Why a connection failed, in words a person can act on: a certificate refused, and
        by whom, where TLS says so; a connection the cloud closed right after the handshake
        (how TLS 1.3 mostly shows a client certificate refused: the alert is seldom read)."""
        chain: list[BaseException] = []
        e: BaseException | None = exc
        while e is not None and len(chain) < 8:
            chain.append(e)
            e = e.__cause__ or e.__context__
        for e in chain:
            if isinstance(e, ssl.SSLError):
                said = tls_refusal(str(e.reason or e), f"site {self.site}", "the cloud")
                if said is not None:
                    return said
        if any(isinstance(e, (EOFError, ssl.SSLZeroReturnError, ssl.SSLEOFError))
               for e in chain[1:]):
            return (f"the cloud closed the connection right after the TLS handshake: it "
                    f"refused the certificate of site {self.site} (check that the operator's "
                    f"authority issued it, `cloudapc-market link issue --site {self.site}`), "
                    f"or it is no cloudapc cloud")
        return str(exc) or type(exc).__name__

    def give_up(self) -> None:
        """The dial under way, if any, is given up: whatever it gets is closed, not used (a
        dial hung past its time, in a thread that cannot be stopped)."""
        with self.lock:
            self.dials += 1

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
