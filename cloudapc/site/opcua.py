"""A plant on OPC UA, as the site reads and writes it (library: asyncua; docs/deployment.md).

:class:`OpcUaGateway` is a :class:`~cloudapc.site.gateway.PlantGateway` over an OPC UA client.
Where each signal lives on the server is a :class:`NodeMap`: for a plant served by
``cloudapc-market plant serve`` the default one (:func:`served_map`), for a real site's own
server a mapping file of signal name to node id (:func:`load_map`). Each sample is three
requests: the readings (one read of every node), the move (one write of every command), and,
on a stepped plant, its ``Step`` method, which advances the simulation one sample and answers
where the actuators were over it.
"""

from __future__ import annotations

import math
import time
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cloudapc.model import PlantModel
from cloudapc.site.gateway import Sensed, Truth

#: the namespace of every node ``plant serve`` makes
PLANT_URI = "urn:cloudapc:plant"


class PlantLinkError(RuntimeError):
    """The plant could not be read or written: the site says so and writes nothing."""


@dataclass(frozen=True)
class NodeMap:
    """Node ids (``ns=I;s=...`` strings) of a plant's signals on an OPC UA server. ``sample``,
    ``mode``, ``step`` and the truth are a served simulation's only: a real plant has none."""

    outputs: dict[str, str]
    inputs: dict[str, str]
    positions: dict[str, str]
    disturbances: dict[str, str] = field(default_factory=dict)
    sample: str | None = None
    mode: str | None = None
    plant: str | None = None  # the plant object, parent of ``step``
    step: str | None = None
    true_states: dict[str, str] = field(default_factory=dict)
    true_outputs: dict[str, str] = field(default_factory=dict)

    def check(self, model: PlantModel, measured: bool) -> None:
        """Every signal the site needs has a node: ValueError naming the first one missing."""
        need = [("outputs", s.name) for s in model.outputs] + [
            ("inputs", s.name) for s in model.inputs] + [
            ("positions", s.name) for s in model.inputs] + (
            [("disturbances", s.name) for s in model.disturbances] if measured else [])
        for kind, name in need:
            if name not in getattr(self, kind):
                raise ValueError(f"the plant's node map has no [{kind}] {name} (plant "
                                 f"{model.name!r} needs one for each of its {kind})")


def node(ns: int, plant: str, *path: str) -> str:
    """The node id ``plant serve`` gives a signal: ``ns=<ns>;s=<plant>.<path...>``."""
    return f"ns={ns};s=" + ".".join((plant, *path))


def served_map(model: PlantModel, ns: int, measured: bool) -> NodeMap:
    """Where ``plant serve`` puts every signal of ``model`` (namespace index ``ns``)."""
    p = model.name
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


def load_map(path: Path) -> NodeMap:
    """A real site's mapping file (TOML: tables ``[outputs]``, ``[inputs]``, ``[positions]``
    and ``[disturbances]`` of signal name = node id; docs/deployment.md)."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"node map {path}: {exc}") from None
    unknown = sorted(set(data) - {"outputs", "inputs", "positions", "disturbances"})
    if unknown:
        raise ValueError(f"node map {path}: unknown table [{unknown[0]}] (tables: outputs, "
                         f"inputs, positions, disturbances)")
    tables: dict[str, dict[str, str]] = {}
    for kind in ("outputs", "inputs", "positions", "disturbances"):
        table = data.get(kind, {})
        if not isinstance(table, dict) or not all(isinstance(v, str) for v in table.values()):
            raise ValueError(f"node map {path}: [{kind}] must map signal names to node id "
                             f"strings such as \"ns=2;s=Tank.Level\"")
        tables[kind] = dict(table)
    return NodeMap(outputs=tables["outputs"], inputs=tables["inputs"],
                   positions=tables["positions"], disturbances=tables["disturbances"])


class OpcUaGateway:
    """The plant at ``url`` through ``nodes`` (default: as ``plant serve`` serves ``model``).

    On a served simulation the plant's own sample counter paces the run: stepped, each
    :meth:`act` calls ``Step``; in real time it waits until the plant has moved on. A real
    plant has no counter: :meth:`act` waits for the next sample by the site's clock, every
    ``model.dt`` times ``seconds_per_unit`` seconds.
    """

    def __init__(self, url: str, model: PlantModel, measured: bool,
                 nodes: NodeMap | None = None, timeout_s: float = 10.0,
                 seconds_per_unit: float = 3600.0) -> None:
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
            if nodes is None:
                ns = self.client.get_namespace_index(PLANT_URI)
                nodes = served_map(model, ns, measured)
            nodes.check(model, measured)
            self.nodes = nodes
            self._prepare(nodes)
        except Exception:
            self.close()
            raise
        self.period_s = model.dt * seconds_per_unit
        self.t0 = time.monotonic()
        self.last: dict[str, Any] | None = None  # the latest reading of every node, by name
        self.k_read = -1

    def _prepare(self, m: NodeMap) -> None:
        get = self.client.get_node
        names = [s.name for s in self.model.outputs]
        self._read_names: list[str] = []
        self._read_nodes: list[Any] = []

        def want(key: str, nodeid: str | None) -> None:
            if nodeid is not None:
                self._read_names.append(key)
                self._read_nodes.append(get(nodeid))

        for n in names:
            want(f"y:{n}", m.outputs[n])
        for s in self.model.disturbances:
            want(f"d:{s.name}", m.disturbances.get(s.name) if self.measured else None)
        for s in self.model.inputs:
            want(f"p:{s.name}", m.positions[s.name])
        want("sample", m.sample)
        want("mode", m.mode)
        for s in self.model.states:
            want(f"x:{s.name}", m.true_states.get(s.name))
        for n in names:
            want(f"t:{n}", m.true_outputs.get(n))
        self._commands = [get(m.inputs[s.name]) for s in self.model.inputs]
        self._plant_node = get(m.plant) if m.plant is not None else None
        self._step = get(m.step) if m.step is not None else None
        self.simulated = all(f"x:{s.name}" in self._read_names for s in self.model.states) and \
            all(f"t:{n}" in self._read_names for n in names)

    def _read(self) -> dict[str, Any]:
        try:
            values = self.client.read_values(self._read_nodes)
        except Exception as exc:
            raise PlantLinkError(f"the plant at {self.url} did not answer a read: "
                                 f"{exc or type(exc).__name__}") from None
        self.last = dict(zip(self._read_names, values, strict=True))
        return self.last

    def _floats(self, got: dict[str, Any], prefix: str, names: Sequence[str]) -> list[float]:
        out = []
        for n in names:
            v = got[f"{prefix}:{n}"]
            out.append(float(v) if isinstance(v, (int, float)) else math.nan)
        return out

    def sense(self, k: int) -> Sensed:
        got = self.last if self.last is not None and self.k_read == k else self._read()
        if "sample" in got and got["sample"] != k:
            raise PlantLinkError(f"the plant is at sample {got['sample']}, the site at {k}: "
                                 f"not its plant's pace (another site driving it?)")
        self.k_read = k
        d = (self._floats(got, "d", [s.name for s in self.model.disturbances])
             if self.measured else None)
        return Sensed(self._floats(got, "y", [s.name for s in self.model.outputs]), d)

    def act(self, k: int, u: Sequence[float]) -> list[float]:
        try:
            self.client.write_values(self._commands, [float(v) for v in u])
            if self._step is not None and self._plant_node is not None and \
                    self.last is not None and self.last.get("mode") == "stepped":
                self._plant_node.call_method(self._step, k)
            else:
                self._wait_past(k)
        except PlantLinkError:
            raise
        except Exception as exc:
            raise PlantLinkError(f"the plant at {self.url} refused the move for sample {k}: "
                                 f"{exc or type(exc).__name__}") from None
        got = self._read()
        self.k_read = k + 1
        return self._floats(got, "p", [s.name for s in self.model.inputs])

    def _wait_past(self, k: int) -> None:
        """Until the plant is at sample ``k + 1``: by its counter, or by the site's clock."""
        if "sample" not in self._read_names:
            delay = self.t0 + (k + 1) * self.period_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            return
        deadline = time.monotonic() + 3 * self.period_s + 10.0
        while self._read()["sample"] <= k:
            if time.monotonic() > deadline:
                raise PlantLinkError(f"the plant at {self.url} has not moved past sample {k}")
            time.sleep(min(0.01, self.period_s / 20))

    def truth(self) -> Truth | None:
        if not self.simulated:
            return None
        got = self.last if self.last is not None else self._read()
        return Truth(self._floats(got, "x", [s.name for s in self.model.states]),
                     self._floats(got, "t", [s.name for s in self.model.outputs]))

    def close(self) -> None:
        try:
            self.client.disconnect()
        except Exception:  # already gone: nothing to close
            self.client.tloop.stop()
