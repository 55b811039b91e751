"""A scenario's simulated plant served on OPC UA (``cloudapc-market plant serve``;
docs/deployment.md).

The plant object ``<plant>`` (copy ``i`` of ``--instances N``: ``<plant>/<i>``, each with its
own state, counter and faults) in the namespace :data:`~cloudapc.site.opcua.PLANT_URI` holds a
variable per measured output (``outputs.<name>``) and measured disturbance
(``disturbances.<name>``), a writable command per input (``inputs.<name>``) with its position
read back (``inputs.<name>.position``), each with its engineering unit and range (the
``EngineeringUnits`` and ``EURange`` properties of an analog item), and the plant's sample
counter ``sample`` and pace ``mode``. Its scenario's sensor and actuator faults are injected
here, as on a real plant: a frozen sensor is a frozen value. Being a simulation, it also shows
the truth behind the readings (``simulation.states.<name>``, ``simulation.outputs.<name>``),
which a real plant has not: the figures of a run and the oracle use it.

Paces: ``stepped`` advances one sample when the site calls ``Step(k)`` after writing its move
(a stale or future ``k`` is refused), which makes a run through real processes
deterministic; ``realtime`` advances every sample time (7.2 s for the surge tank) divided by
``speed``, holding whatever commands are written then. In real time the plant also counts the
samples whose commands were not written while the sample was current (``late``: the site's
move came after the plant had moved on, or never), by the server's own timestamp of each
write, and says how long a sample lasts (``period``, seconds).
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any

from asyncua import Server, ua, uamethod

from cloudapc.model import PlantModel, Signal
from cloudapc.scenarios import Scenario
from cloudapc.site import PlantGateway, simulated
from cloudapc.site.mapped import SECONDS
from cloudapc.site.opcua import PLANT_URI, instance_name, node

log = logging.getLogger("cloudapc.plant")

#: the most copies of the plant one server serves
MAX_INSTANCES = 64


class ServedPlant:
    """One instance of the scenario's plant in the address space, under the object named by
    ``prefix`` (the plant's name; ``<plant>/<i>`` for instance ``i > 0``)."""

    def __init__(self, scenario: Scenario, prefix: str, pace: str, period_s: float = 0.0
                 ) -> None:
        sc = self.scenario = scenario
        self.model: PlantModel = sc.model
        self.plant: PlantGateway = simulated(self.model, sc.true_plant,
                                             sc.disturbance_samples(), sc.disturbance_measured,
                                             sc.faults)
        self.prefix, self.pace, self.period_s = prefix, pace, period_s
        self.k = 0
        self.late = 0  # real time: samples whose commands were not written during them
        self.began = datetime.now(UTC)  # when the current sample was published
        self.N = sc.n_samples
        self.nodes: dict[str, Any] = {}
        self.lock = asyncio.Lock()

    async def build(self, objects: Any, ns: int) -> None:
        """Its object, variables and ``Step``, at sample 0."""
        m = self.model
        obj = await objects.add_object(node(ns, self.prefix), self.prefix)
        add = self._adder(obj, ns)
        for sig in m.outputs:
            await add(("outputs", sig.name), sig)
        if self.scenario.disturbance_measured:
            for sig in m.disturbances:
                await add(("disturbances", sig.name), sig)
        for sig in m.inputs:
            cmd = await add(("inputs", sig.name), sig)
            await cmd.set_writable()
            await add(("inputs", sig.name, "position"), sig)
        for sig in m.states:
            await add(("simulation", "states", sig.name), sig)
        for sig in m.outputs:
            await add(("simulation", "outputs", sig.name), sig)
        self.nodes["sample"] = await obj.add_variable(node(ns, self.prefix, "sample"), "sample",
                                                      0, ua.VariantType.Int64)
        self.nodes["mode"] = await obj.add_variable(node(ns, self.prefix, "mode"), "mode",
                                                    self.pace)
        self.nodes["period"] = await obj.add_variable(node(ns, self.prefix, "period"),
                                                      "period", float(self.period_s),
                                                      ua.VariantType.Double)
        self.nodes["late"] = await obj.add_variable(node(ns, self.prefix, "late"), "late", 0,
                                                    ua.VariantType.Int64)
        await obj.add_method(node(ns, self.prefix, "Step"), "Step", uamethod(self._step),
                             [ua.VariantType.Int64], [ua.VariantType.Int64])

    async def begin(self) -> None:
        u0 = self.model.u_nominal.tolist()
        for sig, v in zip(self.model.inputs, u0, strict=True):
            await self._set(("inputs", sig.name), v)
        await self._publish(u0)

    def _adder(self, obj: Any, ns: int) -> Callable[..., Any]:
        async def add(path: tuple[str, ...], sig: Signal) -> Any:
            v = await obj.add_variable(node(ns, self.prefix, *path), ".".join(path),
                                       float(sig.nominal), ua.VariantType.Double)
            unit = ua.EUInformation(DisplayName=ua.LocalizedText(sig.unit),
                                    Description=ua.LocalizedText(sig.description or sig.name))
            await v.add_property(ua.NodeId(), ua.QualifiedName("EngineeringUnits", 0), unit)
            await v.add_property(ua.NodeId(), ua.QualifiedName("EURange", 0),
                                 ua.Range(Low=sig.lo, High=sig.hi))
            self.nodes[".".join(path)] = v
            return v
        return add

    async def _set(self, key: str | tuple[str, ...], value: float) -> None:
        name = key if isinstance(key, str) else ".".join(key)
        await self.nodes[name].write_value(float(value), ua.VariantType.Double)

    async def _publish(self, positions: list[float]) -> None:
        """Sample ``self.k`` as the site will read it: readings, disturbance, positions over
        the last sample, the truth, and the counter last."""
        m = self.model
        got = self.plant.sense(self.k)  # at the trace's end no disturbance is known
        for sig, v in zip(m.outputs, got.y, strict=True):
            await self._set(("outputs", sig.name), v)
        if got.d is not None and self.scenario.disturbance_measured:
            for sig, v in zip(m.disturbances, got.d, strict=True):
                await self._set(("disturbances", sig.name), v)
        for sig, v in zip(m.inputs, positions, strict=True):
            await self._set(("inputs", sig.name, "position"), v)
        truth = self.plant.truth()
        if truth is not None:
            for sig, v in zip(m.states, truth.x, strict=True):
                await self._set(("simulation", "states", sig.name), v)
            for sig, v in zip(m.outputs, truth.y, strict=True):
                await self._set(("simulation", "outputs", sig.name), v)
        self.began = datetime.now(UTC)  # before the counter: a site quick to write is in time
        await self.nodes["sample"].write_value(self.k, ua.VariantType.Int64)

    async def commanded(self) -> bool:
        """A command was written since the current sample was published."""
        for sig in self.model.inputs:
            dv = await self.nodes[f"inputs.{sig.name}"].read_data_value()
            if dv.ServerTimestamp is not None and dv.ServerTimestamp >= self.began:
                return True
        return False

    async def advance(self) -> None:
        """Sample ``k`` with the commands written now; the plant moves to ``k + 1``."""
        async with self.lock:
            if self.k >= self.N:
                return
            await self._advance()

    async def _advance(self) -> None:
        commands = [await self.nodes[f"inputs.{s.name}"].read_data_value()
                    for s in self.model.inputs]
        if self.pace == "realtime" and any(
                dv.ServerTimestamp is None or dv.ServerTimestamp < self.began for dv in commands):
            self.late += 1  # the site wrote nothing while this sample was current
            await self.nodes["late"].write_value(self.late, ua.VariantType.Int64)
            log.warning("%s sample %d: no command written during it (%d late)", self.prefix,
                        self.k, self.late)
        u = [float(dv.Value.Value) for dv in commands]
        if not all(math.isfinite(v) for v in u):  # a plant holds its valves on nonsense
            log.warning("%s sample %d: non-finite command %s held at the last positions",
                        self.prefix, self.k, u)
            u = [float(await self.nodes[f"inputs.{s.name}.position"].read_value())
                 for s in self.model.inputs]
        positions = self.plant.act(self.k, u)
        self.k += 1
        await self._publish(positions)

    async def _step(self, parent: Any, k: int) -> Any:
        async with self.lock:
            if self.pace != "stepped":
                log.warning("%s Step(%d) refused: the plant runs in real time", self.prefix, k)
                return ua.StatusCode(ua.UInt32(ua.StatusCodes.BadNotSupported))
            if k != self.k or self.k >= self.N:
                log.warning("%s Step(%d) refused: the plant is at sample %d of %d",
                            self.prefix, k, self.k, self.N)
                return ua.StatusCode(ua.UInt32(ua.StatusCodes.BadInvalidArgument))
            await self._advance()
            return self.k


class PlantServer:
    """``instances`` copies of ``scenario``'s plant on ``opc.tcp://host:port/cloudapc``, at
    ``pace`` (``stepped`` or ``realtime``, ``speed`` times faster than the plant). A copy per
    run: the platform's, and each controller alone's (the seed's Table 2)."""

    def __init__(self, scenario: Scenario, host: str = "127.0.0.1", port: int = 4840,
                 pace: str = "stepped", speed: float = 1.0, instances: int = 1) -> None:
        if pace not in ("stepped", "realtime"):
            raise ValueError(f"pace {pace!r}: stepped or realtime")
        if not (speed > 0 and math.isfinite(speed)):
            raise ValueError(f"speed {speed}: a positive number")
        if not 1 <= instances <= MAX_INSTANCES:
            raise ValueError(f"instances {instances}: 1 to {MAX_INSTANCES}")
        if scenario.model.time_unit not in SECONDS:
            raise ValueError(f"plant {scenario.model.name!r}: time unit "
                             f"{scenario.model.time_unit!r} is none of {', '.join(SECONDS)}")
        self.scenario, self.model = scenario, scenario.model
        where = f"[{host}]" if ":" in host else host  # an IPv6 address in a URL
        self.url = f"opc.tcp://{where}:{port}/cloudapc"
        self.pace, self.speed = pace, speed
        self.period_s = scenario.model.dt * SECONDS[scenario.model.time_unit] / speed
        self.plants = [ServedPlant(scenario, instance_name(self.model.name, i), pace,
                                   self.period_s if pace == "realtime" else 0.0)
                       for i in range(instances)]
        self.server = Server()

    async def start(self) -> None:
        """Build the address space and start serving sample 0."""
        s = self.server
        await s.init()
        s.allow_remote_admin(False)  # no client may write past the access levels below
        s.set_endpoint(self.url)
        s.set_server_name(f"cloudapc simulated plant: {self.scenario.name}")
        ns = await s.register_namespace(PLANT_URI)
        for plant in self.plants:
            await plant.build(s.nodes.objects, ns)
        await s.start()
        for plant in self.plants:
            await plant.begin()

    async def run(self) -> None:
        """Serve until cancelled; in real time, advance every sample time over ``speed``, from
        the first command a site writes (the plant waits at sample 0 for its site)."""
        period = self.period_s
        loop = asyncio.get_running_loop()
        if self.pace == "realtime":
            while not any([await p.commanded() for p in self.plants]):
                await asyncio.sleep(0.005)
        t0, k = loop.time(), 0
        while True:
            if self.pace == "realtime" and k < self.scenario.n_samples:
                k += 1
                await asyncio.sleep(max(0.0, t0 + k * period - loop.time()))
                for plant in self.plants:
                    await plant.advance()
            else:
                await asyncio.sleep(3600)

    async def stop(self) -> None:
        await self.server.stop()
