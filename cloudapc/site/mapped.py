"""A real plant on its own OPC UA server, by a mapping file (docs/deployment.md): where each of the
plant model's signals lives on the server, by node id. A real plant has no sample counter, no
``Step`` and no truth: the site keeps the pace with its own clock (a sample every sample time),
reads every mapped node at the start of each sample and writes its move, and the cloud scores on
the site's checked readings.

The file (TOML)::

    url = "opc.tcp://dcs.example:4840"     # may be given on the command line instead
    [outputs]                              # every measured output of the model
    v = "ns=2;s=Tank.Level"
    rho = "ns=2;s=Tank.Density"
    [inputs]                               # every input: the command the site writes
    q_i = "ns=2;s=Feed.Setpoint"
    q_w = "ns=2;s=Water.Setpoint"
    [disturbances]                         # where the scenario measures them
    rho_i = "ns=2;s=Feed.Density"

Read-backs of the actuators are not mapped yet: the site takes its command for where an actuator
went, so it does not find a stuck valve on such a plant. A plant that stops answering is dialled
again (:class:`ReconnectingGateway`); nothing is written to it meanwhile.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from cloudapc.model import PlantModel
from cloudapc.site.clock import PlantClock
from cloudapc.site.gateway import Sensed
from cloudapc.site.opcua import NodeMap, OpcUaGateway, PlantLinkError

log = logging.getLogger("cloudapc.site")

#: the sections of a mapping file, and what each maps
SECTIONS = ("outputs", "inputs", "disturbances")
#: seconds in a plant's time unit, for a clock that keeps its pace
SECONDS = {"h": 3600.0, "min": 60.0, "s": 1.0}


class MappingError(ValueError):
    """A mapping file that does not map the plant: the message names the file and the entry."""


def load_node_map(path: Path, model: PlantModel, measured: bool) -> tuple[str | None, NodeMap]:
    """The server's URL (None: not in the file) and where each signal of ``model`` is."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise MappingError(f"plant map {path}: {exc}") from None
    unknown = set(data) - {"url", *SECTIONS}
    if unknown:
        raise MappingError(f"plant map {path}: unknown entries {', '.join(sorted(unknown))} "
                           f"(url, {', '.join(SECTIONS)})")
    url = data.get("url")
    if url is not None and not (isinstance(url, str) and url.startswith("opc.tcp://")):
        raise MappingError(f"plant map {path}: url {url!r} is not opc.tcp://host:port/...")
    want = {"outputs": [s.name for s in model.outputs], "inputs": [s.name for s in model.inputs],
            "disturbances": [s.name for s in model.disturbances] if measured else []}
    got: dict[str, dict[str, str]] = {}
    for section, names in want.items():
        table = data.get(section, {})
        if not isinstance(table, dict) or not all(
                isinstance(v, str) and v.strip() for v in table.values()):
            raise MappingError(f"plant map {path}: [{section}] maps signal names to node ids "
                               f"(strings such as \"ns=2;s=Tank.Level\")")
        extra, missing = set(table) - set(names), [n for n in names if n not in table]
        if extra:
            raise MappingError(f"plant map {path}: [{section}] {', '.join(sorted(extra))}: "
                               f"the plant {model.name!r} has no such {section[:-1]}")
        if missing:
            raise MappingError(f"plant map {path}: [{section}] lacks {', '.join(missing)}")
        got[section] = dict(table)
    return url, NodeMap(outputs=got["outputs"], inputs=got["inputs"], positions={},
                        disturbances=got["disturbances"])


class MappedGateway(OpcUaGateway):
    """The plant at ``url`` by ``nodes``, sampled every ``period_s`` by the site's own clock
    (from the first sample)."""

    def __init__(self, url: str, nodes: NodeMap, model: PlantModel, measured: bool,
                 period_s: float, timeout_s: float = 10.0) -> None:
        if not period_s > 0:
            raise PlantLinkError(f"a sample time of {period_s} s")
        super().__init__(url, model, measured, timeout_s=timeout_s, nodes=nodes)
        self.clock.start("site", period_s, 0)  # sample 0 begins at the first sense
        #: the commands the plant holds as the site connects: where its actuators stand
        self.u_start = self._commanded()

    def _commanded(self) -> list[float]:
        try:
            values = self.client.read_values(self._commands)
        except Exception as exc:
            raise PlantLinkError(f"the plant at {self.url}: its commands cannot be read: "
                                 f"{exc or type(exc).__name__}") from None
        u = [float(v) if isinstance(v, (int, float)) else math.nan for v in values]
        if not all(math.isfinite(v) for v in u):
            raise PlantLinkError(f"the plant at {self.url} holds commands {u}: not numbers")
        return u

    @property
    def late(self) -> int:
        return len(self.clock.behind)

    def sense(self, k: int) -> Sensed:
        """Sample ``k`` begins ``k`` sample times after the first: the site waits for it. A
        sample the site comes to late begins now and moves the clock on with it (counted where
        it is a whole sample late): the site never runs samples back to back, so that moves are
        never closer than a sample time (the rate limits hold in time, too)."""
        self.clock.begin(k)
        self._read()
        d = (self._floats("d", [s.name for s in self.model.disturbances])
             if self.measured else None)
        return Sensed(self._floats("y", [s.name for s in self.model.outputs]), d)

    def act(self, k: int, u: Sequence[float]) -> list[float]:
        """Write the move; the command stands for where the actuators went (no read-backs)."""
        t0 = time.perf_counter_ns()
        try:
            self.client.write_values(self._commands, [float(v) for v in u])
        except Exception as exc:
            raise PlantLinkError(f"the plant at {self.url} refused the move for sample {k}: "
                                 f"{exc or type(exc).__name__}") from None
        self.clock.wrote(t0)
        return [float(v) for v in u]


class PlantDialer:
    """Dials a plant by ``connect`` in the background, one dial at a time and one every
    ``redial_s`` at most; the gateway a dial got is the next sample's (:meth:`take`)."""

    def __init__(self, connect: Callable[[], MappedGateway], redial_s: float) -> None:
        self.connect, self.redial_s = connect, redial_s
        self.thread: threading.Thread | None = None
        self.dialled: MappedGateway | None = None  # got through, not yet taken
        self.last = -float("inf")  # when the last dial started

    def take(self) -> MappedGateway | None:
        """The gateway a dial got (None: none yet), taken: the dialer dials again from now."""
        got, self.dialled = self.dialled, None
        return got

    def redial(self) -> None:
        """A dial started, unless one is under way, one got through or one began less than
        ``redial_s`` ago."""
        now = time.monotonic()
        if (self.thread is None or not self.thread.is_alive()) and self.dialled is None and (
                now - self.last >= self.redial_s):
            self.last = now
            self.thread = threading.Thread(target=self._dial, daemon=True,
                                           name="cloudapc-site-plant")
            self.thread.start()

    def _dial(self) -> None:
        try:
            self.dialled = self.connect()
        except Exception as exc:  # not there yet: the next sample dials again
            log.debug("site: the plant is not there yet: %s", str(exc) or type(exc).__name__)

    def join(self) -> None:
        """The dial under way, if any, waited for (30 s at most)."""
        if self.thread is not None:
            self.thread.join(timeout=30)

    def close(self) -> None:
        """A gateway dialled and never taken, closed."""
        if self.dialled is not None:
            self.dialled.close()


class ReconnectingGateway:
    """A real plant that may go away: while it cannot be read, the site reads nothing but NaN
    (its checks find every signal faulty, the local PI takes the plant and the site's estimates
    stand in), writes nothing, and dials the plant again in the background every
    ``redial_s``; once it answers, the site reads and writes it again from the next sample."""

    def __init__(self, connect: Callable[[], MappedGateway], model: PlantModel,
                 measured: bool, redial_s: float = 1.0) -> None:
        self.model, self.measured = model, measured
        self.dialer = PlantDialer(connect, redial_s)
        self.inner: MappedGateway | None = connect()  # the first: a failure is the caller's
        self.moved = list(self.inner.u_start)  # where the actuators went, as last known
        self.unread: list[int] = []  # samples it could not read: nothing was written in them
        self.losses = 0
        self.u_start = list(self.moved)
        #: the site's clock across connections, and what the closed ones measured
        self.clock = PlantClock(self.inner.pace, self.inner.period_s)

    @property
    def pace(self) -> str:
        return self.clock.pace

    @property
    def period_s(self) -> float:
        return self.clock.period_s

    def _kept(self, name: str) -> list[Any]:
        got: list[Any] = getattr(self.clock, name)
        return got + (getattr(self.inner.clock, name) if self.inner is not None else [])

    @property
    def read_ns(self) -> list[int]:
        return self._kept("read_ns")

    @property
    def write_ns(self) -> list[int]:
        return self._kept("write_ns")

    @property
    def busy_s(self) -> list[float]:
        return self._kept("busy_s")

    @property
    def behind(self) -> list[int]:
        return self._kept("behind")

    @property
    def late(self) -> int:
        return len(self.behind)

    def sense(self, k: int) -> Sensed:
        if self.inner is None:
            self.inner = self.dialer.take()
            if self.inner is not None:
                self.inner.clock.t0 = self.clock.t0  # the site's clock goes on
                log.warning("site: the plant at %s answers again at sample %d", self.inner.url,
                            k)
        if self.inner is not None:
            try:
                got = self.inner.sense(k)
                self.clock.t0 = self.inner.clock.t0
                return got
            except PlantLinkError as exc:
                self.lost(str(exc))
        self.unread.append(k)
        self.dialer.redial()
        self.clock.idle(k)  # the site keeps its pace while the plant is away
        nan = [math.nan] * self.model.n_y
        return Sensed(nan, [math.nan] * self.model.n_d if self.measured else None)

    def act(self, k: int, u: Sequence[float]) -> list[float]:
        if self.inner is not None:  # it answered this sample's read
            try:
                self.moved = self.inner.act(k, u)
                return self.moved
            except PlantLinkError as exc:
                self.lost(str(exc))
        return list(self.moved)  # nothing written: the actuators stand where they were

    def lost(self, why: str) -> None:
        log.warning("site: %s; nothing is written to it until it answers again", why)
        self.losses += 1
        if self.inner is not None:
            self.clock.t0 = self.inner.clock.t0  # the site's clock goes on without the plant
            self.clock.keep(self.inner.clock)
            self.inner.close()
        self.inner = None

    def truth(self) -> None:
        return None

    def close(self) -> None:
        self.dialer.join()
        if self.inner is not None:
            self.inner.close()
        self.dialer.close()
