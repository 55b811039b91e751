"""The link between a site and the cloud (issue 15): real TLS 1.3 WebSocket connections on
127.0.0.1 with certificates made by the project's own functions. A known site's reports get
moves; a site with another authority's key, an unknown site, a replayed message, a message for
another sample and garbage are each refused with a logged reason."""

from __future__ import annotations

import json
import logging
import os
import stat
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from websockets.sync.client import connect

from cloudapc.link.certs import (
    CLOUD_NAME,
    Identity,
    LinkKeyError,
    issue,
    make_authority,
    site_context,
    site_name,
)
from cloudapc.link.channel import LinkDown, SiteLink
from cloudapc.link.listener import CloudListener
from cloudapc.link.messages import Hello, Move, Report, Welcome, parse
from cloudapc.records import Acted, CloudMove, Event, SiteReport

Y, U = (10.0, 1.4), (600.0, 150.0)
Answer = Callable[[str, Report], tuple[str, tuple[float, ...] | None]]


class Service:
    """A cloud that welcomes a site at the sample it says and answers each report with what
    ``answer`` gives."""

    def __init__(self, answer: Answer) -> None:
        self.answer_of = answer

    def hello(self, site: str, hello: Hello) -> int:
        return hello.k

    def answer(self, site: str, report: Report) -> CloudMove:
        controller, u = self.answer_of(site, report)
        return CloudMove(report.k, controller, u)

    def settle(self, site: str) -> None:
        pass


def listen(keys: dict[str, Identity], answer: Answer) -> CloudListener:
    return CloudListener("127.0.0.1", 0, keys["cloud"], {"tank"}, Service(answer))


def report(k: int, y: tuple[float, ...] = Y, d: tuple[float, ...] | None = None
           ) -> SiteReport:
    return SiteReport(k, y, frozenset(), U, d, False, None, None, (), None)


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Identity]:
    """An operator authority with the cloud's certificate and two sites', and a stranger: a
    site whose certificate another authority signed."""
    ops = tmp_path_factory.mktemp("operator")
    make_authority(ops)
    other = tmp_path_factory.mktemp("stranger")
    make_authority(other)
    return {"cloud": issue(ops, CLOUD_NAME, ("127.0.0.1",)),
            "tank": issue(ops, site_name("tank")), "other": issue(ops, site_name("other")),
            "stranger": issue(other, site_name("tank"))}


@pytest.fixture
def cloud(keys: dict[str, Identity]) -> Iterator[CloudListener]:
    """The cloud, knowing site ``tank`` only, answering each report with lmpc's move: the
    input it was given, plus one."""
    def answer(site: str, r: Report) -> tuple[str, tuple[float, ...] | None]:
        return "lmpc", tuple(v + 1.0 for v in r.u_prev)

    listener = listen(keys, answer).start()
    yield listener
    listener.close()


def _url(cloud: CloudListener) -> str:
    return f"wss://127.0.0.1:{cloud.port}"


def test_a_known_site_gets_the_move_for_each_sample(cloud: CloudListener,
                                                    keys: dict[str, Identity]) -> None:
    site = SiteLink(_url(cloud), keys["tank"], "tank", "case-study")
    site.dial(0)
    try:
        for k in range(3):
            move = site.exchange(report(k, d=(1.5,)), deadline_s=5.0)
            assert move is not None and move.k == k  # numbered 1, 2, 3: in sequence
            assert move.controller == "lmpc" and move.u == (601.0, 151.0)
    finally:
        site.close()
    assert cloud.refused.reasons == [] and site.refused.reasons == []


def test_a_key_another_authority_signed_is_refused_at_the_handshake(
        cloud: CloudListener, keys: dict[str, Identity]) -> None:
    """A site that trusts the operator but whose key another authority signed: the cloud
    refuses it in the TLS handshake, and says why."""
    stranger = keys["stranger"]
    site = SiteLink(_url(cloud), Identity(stranger.cert, stranger.key, keys["tank"].ca),
                    "tank", "case-study", open_timeout_s=5)
    with pytest.raises(LinkDown, match=r"cannot reach the cloud at wss://127.0.0.1:\d+: the "
                                       r"cloud (refused the certificate of site tank in the TLS "
                                       r"handshake \(TLSV1_ALERT_\w+\)|closed the connection "
                                       r"right after the TLS handshake: it refused the "
                                       r"certificate of site tank)"):
        site.dial(0)
    for _ in range(50):  # the cloud's handshake thread logs as the connection drops
        if cloud.refused.reasons:
            break
        time.sleep(0.02)
    (why,) = cloud.refused.reasons
    assert why.startswith("127.0.0.1: refused: TLS handshake failed: the cloud refused the "
                          "certificate of the site at 127.0.0.1 in the TLS handshake "
                          "(CERTIFICATE_VERIFY_FAILED): the authority in the cloud's keys "
                          "folder (ca.pem) did not issue it"), why
    # and the other way round: a site that does not trust the operator never talks to the cloud
    with pytest.raises(LinkDown, match=r"site tank refused the certificate of the cloud in the "
                                       r"TLS handshake \(CERTIFICATE_VERIFY_FAILED\)"):
        SiteLink(_url(cloud), stranger, "tank", "case-study", open_timeout_s=5).dial(0)


def test_an_unknown_site_is_refused_and_logged(cloud: CloudListener, keys: dict[str, Identity],
                                               caplog: pytest.LogCaptureFixture) -> None:
    site = SiteLink(_url(cloud), keys["other"], "other", "case-study")
    with caplog.at_level(logging.WARNING, logger="cloudapc.link"):
        with pytest.raises(LinkDown, match="unknown site"):  # at its hello, or its report
            site.dial(0)
            site.exchange(report(0), deadline_s=5.0)
    assert cloud.refused.reasons == ["127.0.0.1: refused: unknown site 'site:other'"]
    assert "unknown site 'site:other'" in caplog.text


def _raw(cloud: CloudListener, keys: dict[str, Identity]):  # type: ignore[no-untyped-def]
    """A connection as site ``tank`` that sends what the test says, hello first."""
    conn = connect(_url(cloud), ssl=site_context(keys["tank"]), compression=None, proxy=None,
                   legacy=True)
    conn.send(Hello(site="tank", scenario="case-study", k=0).model_dump_json())
    assert Welcome.model_validate_json(conn.recv(timeout=5)).k == 0
    return conn


def test_a_replayed_report_and_one_for_a_past_sample_are_refused(
        cloud: CloudListener, keys: dict[str, Identity]) -> None:
    conn = _raw(cloud, keys)
    try:
        first = Report(seq=1, k=0, y=Y, u_prev=U).model_dump_json()
        conn.send(first)
        assert Move.model_validate_json(conn.recv(timeout=5)).k == 0
        conn.send(first)  # the same message again: a past sample
        conn.send(Report(seq=1, k=1, y=Y, u_prev=U).model_dump_json())  # a number used: replay
        conn.send("{not json")
        conn.send(json.dumps({"kind": "report", "seq": 2, "k": 1, "y": [1e400, 1.0],
                              "u_prev": list(U)}))  # inf is not a reading
        conn.send(Report(seq=2, k=1, y=Y, u_prev=U).model_dump_json())  # the right one
        assert Move.model_validate_json(conn.recv(timeout=5)).k == 1
    finally:
        conn.close()
    reasons = cloud.refused.reasons
    assert reasons[0] == "site tank: refused: a report for sample 0, sample 1 was due (stale)"
    assert reasons[1] == ("site tank: refused: sequence number 1, 1 was taken already "
                          "(replayed or reordered)")
    assert reasons[2].startswith("site tank: refused: garbage: message: Invalid JSON")
    assert reasons[3].startswith("site tank: refused: garbage: report.y")
    assert len(reasons) == 4


def test_the_site_refuses_a_move_for_another_sample_and_a_replayed_one(
        keys: dict[str, Identity]) -> None:
    """A cloud that answers the wrong sample, then repeats itself: the site takes neither."""
    sent: list[Move] = []

    def answer(site: str, r: Report) -> tuple[str, tuple[float, ...] | None]:
        return "lmpc", U

    listener = listen(keys, answer)
    original = listener._serve_site

    def wrong(conn, name, k):  # type: ignore[no-untyped-def]
        raw = conn.recv(timeout=5)
        report = Report.model_validate_json(raw)
        bad = Move(seq=1, k=report.k + 1, controller="lmpc", u=U)
        conn.send(bad.model_dump_json())
        sent.append(bad)
        conn.recv(timeout=5)
        conn.send(bad.model_dump_json())  # seq 1 again: a replay
        conn.recv(timeout=5)
        conn.send(b"\x00\xff garbage")
        original(conn, name, k + 3)

    listener._serve_site = wrong  # type: ignore[method-assign]
    listener.start()
    site = SiteLink(f"wss://127.0.0.1:{listener.port}", keys["tank"], "tank", "case-study")
    try:
        site.dial(0)
        assert site.exchange(report(0), deadline_s=5.0) is None
        assert site.exchange(report(1), deadline_s=5.0) is None
        assert site.exchange(report(2), deadline_s=5.0) is None
    finally:
        site.close()
        listener.close()
    assert site.refused.reasons[0] == "cloud: refused: a move for sample 1, the site is at 0"
    assert site.refused.reasons[1] == ("cloud: refused: sequence number 1, 1 was taken "
                                       "already (replayed or reordered)")
    assert site.refused.reasons[2].startswith("cloud: refused: garbage")


def test_no_move_by_the_deadline_is_no_move(keys: dict[str, Identity]) -> None:
    def slow(site: str, r: Report) -> tuple[str, tuple[float, ...] | None]:
        time.sleep(0.5)
        return "lmpc", U

    listener = listen(keys, slow).start()
    site = SiteLink(f"wss://127.0.0.1:{listener.port}", keys["tank"], "tank", "case-study")
    try:
        site.dial(0)
        assert site.exchange(report(0), deadline_s=0.05) is None
        assert site.refused.reasons == ["cloud: refused: no move for sample 0 within 0.05 s"]
    finally:
        site.close()
        listener.close()


def test_keys_are_made_once_and_the_private_ones_kept_private(tmp_path: Path) -> None:
    ca = make_authority(tmp_path)
    with pytest.raises(LinkKeyError, match="already holds an authority"):
        make_authority(tmp_path)
    me = issue(tmp_path, site_name("tank"))
    with pytest.raises(LinkKeyError, match="has a certificate"):
        issue(tmp_path, site_name("tank"))
    for key in (ca.key, me.key):
        assert stat.S_IMODE(os.stat(key).st_mode) == 0o600
    with pytest.raises(LinkKeyError, match="site name"):
        site_name("tank; rm -rf")
    with pytest.raises(LinkKeyError, match="no authority"):
        issue(tmp_path / "elsewhere", CLOUD_NAME)


def test_the_operator_makes_the_keys_with_the_projects_commands(tmp_path: Path) -> None:
    import subprocess
    import sys

    def cli(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "cloudapc.cli", "link", *args],
                              capture_output=True, text=True, timeout=120,
                              env={**os.environ, "COLUMNS": "300"})

    d = str(tmp_path / "ops")
    assert cli("authority", "--dir", d).returncode == 0
    assert cli("issue", "--dir", d, "--site", "tank").returncode == 0
    assert cli("issue", "--dir", d, "--cloud", "127.0.0.1").returncode == 0
    again = cli("issue", "--dir", d, "--site", "tank")
    assert again.returncode == 2 and again.stderr.strip() == (
        f"cloudapc-market: error: {d}/site_tank.pem exists already: site:tank has a "
        f"certificate")
    both = cli("issue", "--dir", d, "--site", "x", "--cloud", "y")
    assert both.returncode == 2 and "--site NAME or --cloud" in both.stderr
    ops = Path(d)
    me = Identity(ops / "site_tank.pem", ops / "site_tank.key", ops / "ca.pem")
    cloud_id = Identity(ops / "cloud.pem", ops / "cloud.key", ops / "ca.pem")
    listener = CloudListener("127.0.0.1", 0, cloud_id, {"tank"},
                             Service(lambda s, r: ("local-pi", None))).start()
    try:  # the keys the commands made carry a real link
        site = SiteLink(f"wss://127.0.0.1:{listener.port}", me, "tank", "case-study")
        site.dial(0)
        move = site.exchange(report(0), deadline_s=5.0)
        assert move is not None and move.controller == "local-pi" and move.u is None
        site.close()
    finally:
        listener.close()


def test_after_a_late_move_the_site_takes_the_next_ones(keys: dict[str, Identity]) -> None:
    """The cloud is slow once (a stopped process, a long tick): that sample's move comes after
    the deadline and is dropped at the next; the site is not left behind."""
    calls = []

    def once_slow(site: str, r: Report) -> tuple[str, tuple[float, ...] | None]:
        calls.append(r.k)
        if r.k == 1:
            time.sleep(0.3)
        return "lmpc", (float(r.k), 0.0)

    listener = listen(keys, once_slow).start()
    site = SiteLink(f"wss://127.0.0.1:{listener.port}", keys["tank"], "tank", "case-study")
    try:
        site.dial(0)
        got = [site.exchange(report(k), deadline_s=0.1 if k == 1 else 5.0)
               for k in range(5)]
    finally:
        site.close()
        listener.close()
    assert got[1] is None
    assert [m.u for m in got if m is not None] == [(0.0, 0.0), (2.0, 0.0), (3.0, 0.0),
                                                   (4.0, 0.0)]
    assert site.refused.reasons == ["cloud: refused: no move for sample 1 within 0.1 s"]


def test_a_report_the_site_could_not_send_does_not_wedge_the_cloud(
        cloud: CloudListener, keys: dict[str, Identity]) -> None:
    site = SiteLink(_url(cloud), keys["tank"], "tank", "case-study")
    site.dial(0)
    try:
        assert site.exchange(report(0), deadline_s=5.0) is not None
        assert site.exchange(report(1, (float("nan"), 1.4)), deadline_s=5.0) is None
        move = site.exchange(report(2), deadline_s=5.0)  # the cloud resyncs to 2
        assert move is not None and move.k == 2
    finally:
        site.close()
    assert site.refused.reasons == ["site: refused: its report of sample 1 is not sound: "
                                    "Value error, every value must be finite"]
    assert cloud.refused.reasons == []


def test_a_sites_new_connection_replaces_its_old_one(cloud: CloudListener,
                                                     keys: dict[str, Identity]) -> None:
    first = SiteLink(_url(cloud), keys["tank"], "tank", "case-study")
    second = SiteLink(_url(cloud), keys["tank"], "tank", "case-study")
    first.dial(0)
    assert first.exchange(report(0), deadline_s=5.0) is not None
    second.dial(1)
    try:
        assert second.exchange(report(1), deadline_s=5.0) is not None
        with pytest.raises(LinkDown, match="lost"):
            first.exchange(report(1), deadline_s=5.0)
    finally:
        first.close()
        second.close()
    with pytest.raises(LinkDown, match="TLS only"):
        SiteLink(_url(cloud).replace("wss:", "ws:"), keys["tank"], "tank", "x").dial(0)


def test_what_the_site_did_crosses_the_wire_whole() -> None:
    """A report's record of what the site did over the last sample, ``resumed`` included (the
    local PI starting again after a hold, which the cloud's copy of it follows), is the same
    record after its JSON frame."""
    event = Event(4, 4 * 0.002, "fault-cleared", "site", "readings back and checked")
    for resumed in (False, True):
        acted = Acted(4, "local-pi", "site", True, frozenset({"v"}), (event,), resumed)
        rep = SiteReport(5, Y, frozenset(), U, None, False, None, None, (), acted)
        got = parse(Report.of(7, rep).model_dump_json())
        assert isinstance(got, Report)
        assert got.site_report(0.002).acted == acted
