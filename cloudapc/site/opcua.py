"""A plant on OPC UA, as the site reads and writes it (library: asyncua; docs/deployment.md).

:class:`OpcUaGateway` is a :class:`~cloudapc.site.gateway.PlantGateway` over an OPC UA client.
Where each signal lives on the server is a :class:`NodeMap`, as ``cloudapc-market plant serve``
lays it out (:func:`served_map`). Each sample is three requests: the readings (one read of
every node), the move (one write of every command), and the plant's ``Step`` method, which
advances the simulation one sample. For now the gateway runs a stepped, simulated plant only:
it is what makes a run through real processes the simulation's to the last bit. A real
plant (its own node ids, no truth, its own pace) comes with the site process of issue 15.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from cloudapc.model import PlantModel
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
    sample: str
    mode: str
    plant: str  # the plant object, parent of ``step``
    step: str
    true_states: dict[str, str]
    true_outputs: dict[str, str]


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
        sample=node(ns, p, "sample"), mode=node(ns, p, "mode"), plant=node(ns, p),
        step=node(ns, p, "Step"),
        true_states={s.name: node(ns, p, "simulation", "states", s.name) for s in model.states},
        true_outputs={s.name: node(ns, p, "simulation", "outputs", s.name)
                      for s in model.outputs})


class OpcUaGateway:
    """Copy ``instance`` of the stepped, simulated plant ``plant serve`` serves at ``url``."""

    def __init__(self, url: str, model: PlantModel, measured: bool, instance: int = 0,
                 timeout_s: float = 10.0) -> None:
        from asyncua import sync  # imported here: only a site on OPC UA needs it

        self.model, self.measured, self.url = model, measured, url
        self.client = sync.Client(url, timeout=timeout_s)
        try:
            self.client.connect()
        except Exception as exc:
            self.client.tloop.stop()
            raise PlantLinkError(f"cannot reach the plant at {url}: {exc or type(exc).__name__}"
                                 ) from None
        try:
            self._prepare(served_map(model, self.client.get_namespace_index(PLANT_URI),
                                     measured, instance))
            got = self._read(strict=True)  # every node once: a missing one is named now
        except Exception as exc:
            self.close()
            what = (f"copy {instance} of the plant" if instance else "the plant")
            raise PlantLinkError(f"{url} serves no {what} {model.name!r} (`plant serve "
                                 f"--instances N` serves N copies): {exc or type(exc).__name__}"
                                 ) from None
        if got["mode"] != "stepped":
            self.close()
            raise PlantLinkError(f"the plant at {url} runs in {got['mode']!r} time: running "
                                 f"on it needs `plant serve --stepped` (real time comes with "
                                 f"the site process)")
        self.k_read = int(got["sample"])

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
            want(f"p:{s.name}", m.positions[s.name])
        want("sample", m.sample)
        want("mode", m.mode)
        for s in self.model.states:
            want(f"x:{s.name}", m.true_states[s.name])
        for s in self.model.outputs:
            want(f"t:{s.name}", m.true_outputs[s.name])
        self._commands = [get(m.inputs[s.name]) for s in self.model.inputs]
        self._plant_node, self._step = get(m.plant), get(m.step)

    def _read(self, strict: bool = False) -> dict[str, Any]:
        """Every node in one request. A signal whose status is not Good reads as NaN (the site
        finds it faulty); the counter and pace must be Good, and with ``strict`` every node."""
        try:
            values = self.client.read_attributes(self._nodes)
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
            if name in ("sample", "mode"):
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

    def sense(self, k: int) -> Sensed:
        if self.k_read != k:
            self._read()
            self.k_read = int(self.last["sample"])
        if self.k_read != k:
            raise PlantLinkError(f"the plant is at sample {self.k_read}, the site at {k}: "
                                 f"another site is driving it, or it was restarted")
        d = (self._floats("d", [s.name for s in self.model.disturbances])
             if self.measured else None)
        return Sensed(self._floats("y", [s.name for s in self.model.outputs]), d)

    def act(self, k: int, u: Sequence[float]) -> list[float]:
        """Write the move, then ``Step(k)``: the plant refuses a step for any other sample, so
        a move never reaches a sample it was not made for."""
        try:
            self.client.write_values(self._commands, [float(v) for v in u])
            self._plant_node.call_method(self._step, k)
        except Exception as exc:
            raise PlantLinkError(f"the plant at {self.url} refused the move for sample {k}: "
                                 f"{exc or type(exc).__name__}") from None
        self._read()
        self.k_read = int(self.last["sample"])
        return self._floats("p", [s.name for s in self.model.inputs])

    def truth(self) -> Truth:
        return Truth(self._floats("x", [s.name for s in self.model.states]),
                     self._floats("t", [s.name for s in self.model.outputs]))

    def close(self) -> None:
        try:
            self.client.disconnect()
        except Exception:  # already gone: nothing to close
            self.client.tloop.stop()
