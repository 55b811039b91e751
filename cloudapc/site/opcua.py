"""A plant on OPC UA, as the site reads and writes it (library: asyncua; docs/deployment.md).

:class:`OpcUaGateway` is a :class:`~cloudapc.site.gateway.PlantGateway` over an OPC UA client.
Where each signal lives on the server is a :class:`NodeMap`, as ``cloudapc-market plant serve``
lays it out (:func:`served_map`). Each sample is three requests: the readings (one read of
every node), the move (one write of every command), and the plant's ``Step`` method, which
advances the simulation one sample: a stepped run through real processes is the simulation's
to the last bit. A plant in real time (``plant serve --speed N``) moves by its own clock: the
site waits for each sample, writes its move while the sample is current, and the plant counts
the samples it got no move in (``late``). This gateway knows the node ids ``plant serve``
lays out; a real plant's own are mapped by a file (``mapped.py``, a subclass of this one).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from cloudapc.model import PlantModel
from cloudapc.site.clock import PlantClock
from cloudapc.site.gateway import Sensed, Truth

#: the namespace of every node ``plant serve`` makes
PLANT_URI = "urn:cloudapc:plant"


class PlantLinkError(RuntimeError):
    """The plant could not be read or written: the site says so and writes nothing."""


@dataclass(frozen=True)
class NodeMap:
    """Node ids (``ns=I;s=...`` strings) of a served plant's signals, its counter, pace and
    ``Step`` method, and the simulation's truth behind the readings."""

    outputs: dict[str, str]
    inputs: dict[str, str]
    positions: dict[str, str]
    disturbances: dict[str, str]
    sample: str | None = None  # a simulated plant's (a real plant has none of these)
    mode: str | None = None
    period: str | None = None
    late: str | None = None
    plant: str | None = None  # the plant object, parent of ``step``
    step: str | None = None
    true_states: dict[str, str] = field(default_factory=dict)
    true_outputs: dict[str, str] = field(default_factory=dict)


def node(ns: int, plant: str, *path: str) -> str:
    """The node id ``plant serve`` gives a signal: ``ns=<ns>;s=<plant>.<path...>``."""
    return f"ns={ns};s=" + ".".join((plant, *path))


def instance_name(plant: str, instance: int) -> str:
    """The object of copy ``instance`` of ``plant`` on a ``plant serve --instances`` server."""
    return plant if instance == 0 else f"{plant}/{instance}"


def served_map(model: PlantModel, ns: int, measured: bool, instance: int = 0) -> NodeMap:
    """Where ``plant serve`` puts every signal of copy ``instance`` of ``model`` (namespace
    index ``ns``)."""
    p = instance_name(model.name, instance)
    return NodeMap(
        outputs={s.name: node(ns, p, "outputs", s.name) for s in model.outputs},
        inputs={s.name: node(ns, p, "inputs", s.name) for s in model.inputs},
        positions={s.name: node(ns, p, "inputs", s.name, "position") for s in model.inputs},
        disturbances=({s.name: node(ns, p, "disturbances", s.name) for s in model.disturbances}
                      if measured else {}),
        sample=node(ns, p, "sample"), mode=node(ns, p, "mode"), period=node(ns, p, "period"),
        late=node(ns, p, "late"), plant=node(ns, p),
        step=node(ns, p, "Step"),
        true_states={s.name: node(ns, p, "simulation", "states", s.name) for s in model.states},
        true_outputs={s.name: node(ns, p, "simulation", "outputs", s.name)
                      for s in model.outputs})


class OpcUaGateway:
    """Copy ``instance`` of the simulated plant ``plant serve`` serves at ``url``: stepped,
    or with ``realtime`` also one that runs by its own clock."""

    def __init__(self, url: str, model: PlantModel, measured: bool, instance: int = 0,
                 timeout_s: float = 10.0, realtime: bool = False,
                 nodes: NodeMap | None = None) -> None:
        """``nodes``: where a plant that is not ``plant serve``'s keeps each signal
        (``mapped.py``); the rest of the set-up is then the subclass's."""
        from asyncua import sync  # imported here: only a site on OPC UA needs it

        self.model, self.measured, self.url = model, measured, url
        self.clock = PlantClock()  # its pace, and what each read and write took
        self.client = sync.Client(url, timeout=timeout_s)
        try:
            self.client.connect()
        except Exception as exc:
            self.client.tloop.stop()
            raise PlantLinkError(f"cannot reach the plant at {url}: {exc or type(exc).__name__}"
                                 ) from None
        try:
            self._prepare(served_map(model, self.client.get_namespace_index(PLANT_URI),
                                     measured, instance) if nodes is None else nodes)
            got = self._read(strict=True)  # every node once: a missing one is named now
        except Exception as exc:
            self.close()
            what = (f"copy {instance} of the plant" if instance else "the plant")
            raise PlantLinkError(f"{url} serves no {what} {model.name!r} (`plant serve "
                                 f"--instances N` serves N copies): {exc or type(exc).__name__}"
                                 if nodes is None else f"{url}: {exc or type(exc).__name__}"
                                 ) from None
        if nodes is not None:
            return
        pace = str(got["mode"])
        if pace != "stepped" and not realtime:
            self.close()
            raise PlantLinkError(f"the plant at {url} runs in {pace!r} time: `compete "
                                 f"--plant` needs `plant serve --stepped` (a plant in real time "
                                 f"is the site process's: `cloudapc-market site`)")
        period_s = float(got["period"])
        if pace != "stepped" and not (period_s > 0):
            self.close()
            raise PlantLinkError(f"the plant at {url} runs in real time with a period of "
                                 f"{period_s} s")
        self.clock.start(pace, period_s, int(got["sample"]))

    @property
    def pace(self) -> str:
        """How the plant keeps its time: ``stepped``, ``realtime`` or (``mapped.py``) the
        site's own, ``site``."""
        return self.clock.pace

    @property
    def period_s(self) -> float:
        """Real time: the seconds a sample takes."""
        return self.clock.period_s

    @property
    def behind(self) -> list[int]:
        """Real time: the samples the site found the plant already past (it fell behind)."""
        return self.clock.behind

    @property
    def read_ns(self) -> list[int]:
        """What each read of the plant took."""
        return self.clock.read_ns

    @property
    def write_ns(self) -> list[int]:
        """What each write of a move took."""
        return self.clock.write_ns

    @property
    def busy_s(self) -> list[float]:
        """Real time: for each sample, from seeing it to its move written."""
        return self.clock.busy_s

    def _prepare(self, m: NodeMap) -> None:
        get = self.client.get_node
        self._names: list[str] = []
        self._nodes: list[Any] = []

        def want(key: str, nodeid: str | None) -> None:
            if nodeid is not None:
                self._names.append(key)
                self._nodes.append(get(nodeid))

        for s in self.model.outputs:
            want(f"y:{s.name}", m.outputs[s.name])
        for s in self.model.disturbances:
            want(f"d:{s.name}", m.disturbances.get(s.name))
        for s in self.model.inputs:
            want(f"p:{s.name}", m.positions.get(s.name))
        want("sample", m.sample)
        want("mode", m.mode)
        want("period", m.period)
        want("late", m.late)
        for s in self.model.states:
            want(f"x:{s.name}", m.true_states.get(s.name))
        for s in self.model.outputs:
            want(f"t:{s.name}", m.true_outputs.get(s.name))
        self._truthful = bool(m.true_states)
        self._commands = [get(m.inputs[s.name]) for s in self.model.inputs]
        self._plant_node = None if m.plant is None else get(m.plant)
        self._step = None if m.step is None else get(m.step)

    def _read(self, strict: bool = False) -> dict[str, Any]:
        """Every node in one request. A signal whose status is not Good reads as NaN (the site
        finds it faulty); the counter and pace must be Good, and with ``strict`` every node."""
        t0 = time.perf_counter_ns()
        try:
            values = self.client.read_attributes(self._nodes)
            self.clock.read(t0)
        except Exception as exc:
            raise PlantLinkError(f"the plant at {self.url} did not answer a read: "
                                 f"{exc or type(exc).__name__}") from None
        got: dict[str, Any] = {}
        for name, node_, dv in zip(self._names, self._nodes, values, strict=True):
            good = dv.StatusCode is None or dv.StatusCode.is_good()
            if strict and not good:
                raise PlantLinkError(f"node {node_.nodeid.to_string()} ({name}) reads "
                                     f"{dv.StatusCode.name}")
            v = dv.Value.Value if dv.Value is not None else None
            if name in ("sample", "mode", "period", "late"):
                if not good or v is None:
                    raise PlantLinkError(f"the plant at {self.url}: its {name} reads "
                                         f"{dv.StatusCode}")
                got[name] = v
            else:
                got[name] = float(v) if good and isinstance(v, (int, float)) else math.nan
        self.last = got
        return got

    def _floats(self, prefix: str, names: Sequence[str]) -> list[float]:
        return [self.last[f"{prefix}:{n}"] for n in names]

    @property
    def late(self) -> int:
        """Real time: the samples the plant got no move in, as it counted them."""
        return int(self.last["late"])

    def _reread(self) -> None:
        """Read again; where the plant has moved on, the sample began at the latest when this
        read started (taken as its start: an estimate early by at most one read, never late,
        so that the wait for the next sample cannot creep behind the plant's clock)."""
        started = time.monotonic()
        self._read()
        self.clock.saw(int(self.last["sample"]), started)

    def _wait_for(self, k: int) -> None:
        """Real time: read until the plant is at sample ``k`` or past it: asleep until just
        before the sample is due, then a read every 1 % of the period. PlantLinkError if its
        clock stops."""
        clock = self.clock
        period = clock.period_s
        due = clock.due(k)
        give_up = time.monotonic() + (k - clock.k + 5) * period + 10.0
        time.sleep(max(0.0, due - 0.05 * period - time.monotonic()))
        self._reread()
        while clock.k < k:
            if time.monotonic() > give_up:
                raise PlantLinkError(f"the plant at {self.url} stopped at sample "
                                     f"{clock.k}: its clock no longer runs")
            time.sleep(period / 100)
            self._reread()

    def sense(self, k: int) -> Sensed:
        clock = self.clock
        if clock.pace != "stepped":
            if clock.k < k:
                self._wait_for(k)
            if clock.k > k:  # the plant moved on before the site was ready for it
                clock.behind.append(k)
        elif clock.k != k:
            self._read()
            clock.k = int(self.last["sample"])
        if clock.pace == "stepped" and clock.k != k:
            raise PlantLinkError(f"the plant is at sample {clock.k}, the site at {k}: "
                                 f"another site is driving it, or it was restarted")
        d = (self._floats("d", [s.name for s in self.model.disturbances])
             if self.measured else None)
        return Sensed(self._floats("y", [s.name for s in self.model.outputs]), d,
                      clock.sensing())

    def act(self, k: int, u: Sequence[float]) -> list[float]:
        """Write the move; stepped, then ``Step(k)`` (the plant refuses a step for any other
        sample, so a move never reaches a sample it was not made for); in real time, wait for
        the plant to move on. Where the actuators were over the sample, read back."""
        stepped = self.clock.pace == "stepped"
        if not stepped and self.clock.k != k:  # sample k is gone: never write it
            self._wait_for(k + 1)
            return self._floats("p", [s.name for s in self.model.inputs])
        t0 = time.perf_counter_ns()
        try:
            self.client.write_values(self._commands, [float(v) for v in u])
            self.clock.wrote(t0)
            if stepped:
                assert self._plant_node is not None  # a served plant has its Step
                self._plant_node.call_method(self._step, k)
        except Exception as exc:
            raise PlantLinkError(f"the plant at {self.url} refused the move for sample {k}: "
                                 f"{exc or type(exc).__name__}") from None
        if stepped:
            self._read()
            self.clock.k = int(self.last["sample"])
        else:
            self._wait_for(k + 1)
        return self._floats("p", [s.name for s in self.model.inputs])

    def truth(self) -> Truth | None:
        """The simulation's truth behind the readings; None where the server shows none (a
        real plant)."""
        if not self._truthful:
            return None
        return Truth(self._floats("x", [s.name for s in self.model.states]),
                     self._floats("t", [s.name for s in self.model.outputs]))

    def close(self) -> None:
        try:
            self.client.disconnect()
        except Exception:  # already gone: nothing to close
            self.client.tloop.stop()
