"""Plugin discovery from entry-point metadata and loading through pluggy."""

from __future__ import annotations

import subprocess
import sys
import types
from importlib.metadata import EntryPoint

import pytest

from cloudapc.market import (
    Budget,
    InProcessSession,
    PluginEntry,
    SessionError,
    UnknownPlugin,
    find_plugin,
    installed_plugins,
    load_controller,
)
from cloudapc.model import SURGE_TANK
from cloudapc.model.spec import plant_spec
from cloudapc.protocol import ENTRY_POINT_GROUP, Controller, ControllerInfo, Observation, hookimpl
from cloudapc.wire import Tick

REFERENCE = {
    "inverse": ("cloudapc-vendor-inverse", "cloudapc_vendor_inverse", "ModifiedInverse"),
    "lmpc": ("cloudapc-vendor-lmpc", "cloudapc_vendor_lmpc", "LinearMPC"),
    "nmpc": ("cloudapc-vendor-nmpc", "cloudapc_vendor_nmpc", "NonlinearMPC"),
}


def _by_name() -> dict[str, PluginEntry]:
    return {p.name: p for p in installed_plugins()}


def test_installed_plugins_lists_the_reference_vendors():
    plugins = _by_name()
    assert set(REFERENCE) <= set(plugins)
    for name, (dist, module, _) in REFERENCE.items():
        p = plugins[name]
        assert p.distribution == dist
        assert p.value == module
        assert p.version == "0.1.0"
        assert p.entry_point.group == ENTRY_POINT_GROUP


def test_installed_plugins_sorted_and_unique():
    names = [p.name for p in installed_plugins()]
    assert names == sorted(names)
    assert len(names) == len(set(names))


def test_discovery_imports_no_plugin_module():
    """Listing plugins reads metadata only: a broken plugin cannot break the listing."""
    code = ("import sys; from cloudapc.market import installed_plugins; "
            "names = [p.name for p in installed_plugins()]; "
            "print(sorted(m for m in sys.modules if m.startswith('cloudapc_vendor'))); "
            "print(names)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=60).stdout.splitlines()
    assert out[0] == "[]"
    assert all(n in out[1] for n in REFERENCE)


@pytest.mark.parametrize("name", list(REFERENCE))
def test_find_plugin_by_name(name):
    p = find_plugin(name)
    assert p.name == name and p.distribution == REFERENCE[name][0]


def test_find_unknown_plugin_names_the_installed_ones():
    with pytest.raises(UnknownPlugin) as err:
        find_plugin("nope")
    msg = str(err.value)
    assert "'nope'" in msg
    for name in REFERENCE:
        assert name in msg
    assert isinstance(err.value, LookupError)


@pytest.mark.parametrize("name", list(REFERENCE))
def test_load_controller_returns_a_fresh_controller(name):
    first = load_controller(find_plugin(name))
    second = load_controller(find_plugin(name))
    assert isinstance(first, Controller)
    assert type(first).__name__ == REFERENCE[name][2]
    assert type(first).__module__ == REFERENCE[name][1]
    assert first is not second
    info = type(first).info
    assert isinstance(info, ControllerInfo)
    assert info.name == name


@pytest.mark.parametrize("name", list(REFERENCE))
def test_in_process_session_from_a_plugin_entry(name):
    """``InProcessSession`` loads an installed plugin itself, and a fresh one after stop()."""
    s = InProcessSession(name, find_plugin(name), 2)
    assert s.hosting == "in-process" and s.info.name == name
    assert type(s.controller).__name__ == REFERENCE[name][2]
    s.start(plant_spec(SURGE_TANK, [1e-3, 1.0]))
    obs = Observation(k=0, t=0.0, y=(10.0, 1.4), r=(10.0, 1.4), u_prev=(600.0, 150.0))
    s.submit(Tick(k=0, shadow=obs, real=obs, mode="handover"), Budget.simulated(1.0, 1.0))
    res = s.collect()
    assert res.verdict is None, res.detail
    assert len(res.u) == 2 and len(res.shadow_u) == 2
    first = s.controller
    s.stop()
    s.start(plant_spec(SURGE_TANK, [1e-3, 1.0]))  # a fresh instance is made at the restart
    assert s.controller is not first and type(s.controller) is type(first)


# -- broken plugins: a SessionError naming the plugin, never another exception -----------------
def _entry(name: str, module: str) -> PluginEntry:
    ep = EntryPoint(name=name, value=module, group=ENTRY_POINT_GROUP)
    return PluginEntry(name=name, value=module, distribution=f"dist-{name}", version="9.9",
                       entry_point=ep)


class _Good(Controller):
    info = ControllerInfo(name="good", version="1", vendor="test")

    def init(self, spec):
        pass

    def shadow_step(self, obs):
        return obs.u_prev

    def step(self, obs):
        return obs.u_prev


def _module(monkeypatch, name: str, **attrs) -> str:
    mod = types.ModuleType(name)
    for k, v in attrs.items():
        setattr(mod, k, v)
    monkeypatch.setitem(sys.modules, name, mod)
    return name


def test_load_a_plugin_module_of_our_own(monkeypatch):
    @hookimpl
    def cloudapc_controller():
        return _Good()

    module = _module(monkeypatch, "fake_vendor_good", cloudapc_controller=cloudapc_controller)
    entry = _entry("good", module)
    assert isinstance(load_controller(entry), _Good)


def _broken_modules(monkeypatch) -> dict[str, str]:
    @hookimpl
    def returns_object():
        return object()

    @hookimpl
    def raises():
        raise RuntimeError("licence server unreachable")

    @hookimpl
    def cloudapc_controler():      # misspelt hook: pluggy's check_pending must reject it
        return _Good()

    return {
        "missing": "fake_vendor_that_is_not_installed",
        "no-hook": _module(monkeypatch, "fake_vendor_no_hook"),
        "not-a-controller": _module(monkeypatch, "fake_vendor_object",
                                    cloudapc_controller=returns_object),
        "hook-raises": _module(monkeypatch, "fake_vendor_raises", cloudapc_controller=raises),
        "misspelt": _module(monkeypatch, "fake_vendor_misspelt",
                            cloudapc_controler=cloudapc_controler),
    }


@pytest.mark.parametrize("kind", ["missing", "no-hook", "not-a-controller", "hook-raises",
                                  "misspelt"])
def test_broken_plugin_gives_a_session_error_naming_it(monkeypatch, kind):
    module = _broken_modules(monkeypatch)[kind]
    with pytest.raises(SessionError) as err:
        load_controller(_entry(f"broken-{kind}", module))
    assert f"broken-{kind}" in str(err.value)


@pytest.mark.parametrize("kind", ["missing", "no-hook", "not-a-controller", "hook-raises",
                                  "misspelt"])
def test_in_process_session_of_a_broken_plugin_is_a_session_error(monkeypatch, kind):
    module = _broken_modules(monkeypatch)[kind]
    with pytest.raises(SessionError) as err:
        InProcessSession(f"broken-{kind}", _entry(f"broken-{kind}", module), 2)
    assert f"broken-{kind}" in str(err.value)
