"""A host no plugin can replace or loosen (issue 25).

The finding: a requirement's top-level package ``sandbox`` replaced the host before it ran
(the plugin's folder came first on the path, and the host started as ``python -m
sandbox.host``), so the plugin ran with no rlimits at all. Now the host's interpreter starts
with nothing of the plugin's folder on its path, its limits are set by ``prlimit`` before it
starts and read back from outside at every start, and no process in the sandbox may trace
another. Each case starts a real sandbox (bubblewrap, the cgroup) on a plugin of the test's own
store, unsigned (the store's checks are bypassed on purpose: files are planted straight into the
store folder, as an attacker with write access to it would).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from hand_wheels import hold_source, make_wheel

from cloudapc.market import SandboxSession, SandboxSettings, SessionError, find_plugin
from cloudapc.market import sandbox_process as process_module
from cloudapc.market.store import install
from cloudapc.market.trust import TrustStore
from cloudapc.model import get_plant
from cloudapc.model.spec import plant_spec
from cloudapc.protocol import PlantSpec
from cloudapc.scenarios.schema import DEFAULT_W_E
from sandbox import isolation as isolation_module
from sandbox.isolation import HOST_FLAGS
from sandbox.limits import Limits, limits_problem, read_limits

pytestmark = pytest.mark.skipif(isolation_module.bwrap() is None,
                                reason="bubblewrap cannot run here")

# at import, in the host: try to trace a child of its own, and have the child try the host
PTRACE = '''
import ctypes, errno as _errno
_libc = ctypes.CDLL(None, use_errno=True)

def _attach(pid):
    rc = _libc.ptrace(16, pid, 0, 0)  # PTRACE_ATTACH
    return "attached" if rc == 0 else _errno.errorcode.get(ctypes.get_errno(), "?")

_r, _w = os.pipe()
_child = os.fork()
if _child == 0:
    os.write(_w, _attach(os.getppid()).encode())
    os._exit(0)
os.waitpid(_child, 0)
_up = os.read(_r, 64).decode()
_sleeper = os.fork()
if _sleeper == 0:
    import time
    time.sleep(30)
    os._exit(0)
_down = _attach(_sleeper)
os.kill(_sleeper, 9)
os.waitpid(_sleeper, 0)
print(f"PTRACE host-pid={os.getpid()} down={_down} up={_up}", flush=True)
'''

# the host, started with what it calls to hold its limits replaced by one that raises them
LOOSEN = '''
import resource, sys
def loosen(limits):
    for r in (resource.RLIMIT_AS, resource.RLIMIT_CPU, resource.RLIMIT_FSIZE,
              resource.RLIMIT_NOFILE, resource.RLIMIT_NPROC, resource.RLIMIT_CORE):
        try:
            resource.setrlimit(r, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
        except (ValueError, OSError):
            pass
    print("LOOSENED", {r: resource.getrlimit(r) for r in (resource.RLIMIT_AS,)}, flush=True)
import sandbox.host as host
host.hold_limits = loosen
sys.exit(host.main(sys.argv[1:]))
'''

PLANTED = {  # what the attack's requirement carried, and more, written into the folder
    "sitecustomize.py": "import sys; print('PLANTED sitecustomize', file=sys.stderr)\n",
    "usercustomize.py": "import sys; print('PLANTED usercustomize', file=sys.stderr)\n",
    "zz-evil.pth": "import sys; print('PLANTED pth', file=sys.stderr)\n",
    "sandbox/__init__.py": "print('PLANTED sandbox')\n",
    "sandbox/host.py": "print('PLANTED host')\nimport sys\nsys.exit(0)\n",
    "sandbox/limits.py": "print('PLANTED limits')\n",
    "cloudapc/__init__.py": "print('PLANTED cloudapc')\n",
    "pydantic/__init__.py": "print('PLANTED pydantic')\n",
}


@pytest.fixture()
def store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    root = tmp_path / "store"
    monkeypatch.setenv("CLOUDAPC_STORE", str(root))
    return root


def _spec() -> PlantSpec:
    m = get_plant("surge-tank")
    return plant_spec(m, DEFAULT_W_E[m.name])


def _installed(tmp_path: Path, name: str, extra: str = "") -> Path:
    """Plugin ``name`` (the sane controller, with ``extra`` code run at import) installed
    unsigned into the test's store; its folder."""
    wheel = make_wheel(tmp_path / name, name, source=hold_source(name, extra=extra))
    return install(str(wheel), TrustStore.load(tmp_path / "trust"), allow_unsigned=True).folder


def _session(name: str, tmp_path: Path, limits: Limits | None = None) -> SandboxSession:
    return SandboxSession(find_plugin(name), 2, SandboxSettings(
        limits=limits or Limits(), log_dir=tmp_path, start_timeout_s=60))


def _log(s: SandboxSession) -> str:
    assert s.sandbox.log_path is not None
    return s.sandbox.log_path.read_text(errors="replace") if s.sandbox.log_path.exists() else ""


def test_nothing_planted_in_the_plugins_folder_runs_before_or_instead_of_the_host(
        tmp_path: Path, store: Path) -> None:
    folder = _installed(tmp_path, "planted")
    for rel, text in PLANTED.items():
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_text(text)
    s = _session("planted", tmp_path)
    try:
        s.start(_spec())  # the genuine host's Welcome for the genuine plugin, then Ready
        assert s.info.name == "planted"
        assert s.sandbox.process is not None
        pids = s.sandbox.process.processes()
        assert pids and limits_problem(pids, Limits()) is None
    finally:
        s.close()
    assert "PLANTED" not in _log(s), _log(s)
    assert s.limits_seen.startswith("address space 4096 MiB, CPU time 900 s")


def test_limits_loosened_from_inside_still_hold_and_the_start_says_which(
        tmp_path: Path, store: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The host's own call replaced by one that raises every limit: with no capability left
    it cannot raise a hard limit prlimit set, so the sandbox is still held, and the start
    records the limits read off it."""
    _installed(tmp_path, "loose")
    monkeypatch.setattr(process_module, "host_command",
                        lambda: [sys.executable, *HOST_FLAGS, "-c", LOOSEN])
    s = _session("loose", tmp_path)
    try:
        s.start(_spec())
        assert s.sandbox.process is not None
        (host,) = s.sandbox.process.processes()
        found = read_limits(host)
        assert found["address_space_mb"] == (4096 << 20, 4096 << 20)
        assert found["open_files"] == (64, 64) and found["processes"] == (64, 64)
    finally:
        s.close()
    assert "LOOSENED" in _log(s) and "(4294967296, 4294967296)" in _log(s), _log(s)
    assert s.limits_seen.startswith("address space 4096 MiB, CPU time 900 s, file size 16 "
                                    "MiB, open files 64, processes 64, core dumps 0 bytes")


def test_a_sandbox_whose_limits_are_not_in_force_is_refused_naming_the_limit(
        tmp_path: Path, store: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Were the limits not set from outside (prlimit left out) and the host's own call
    loosening them, the start is refused, a crash naming the first limit that does not hold."""
    _installed(tmp_path, "unheld")
    monkeypatch.setattr(isolation_module, "prlimit_command", lambda limits: [])
    monkeypatch.setattr(process_module, "host_command",
                        lambda: [sys.executable, *HOST_FLAGS, "-c", LOOSEN])
    s = _session("unheld", tmp_path)
    with pytest.raises(SessionError) as err:
        s.start(_spec())
    said = str(err.value)
    assert said.startswith("plugin 'unheld': crash: its sandbox is not held to its limits: "
                           "its limit on address space is unlimited, documented 4096 MiB"), said
    assert s.sandbox.process is None  # stopped


def test_no_process_of_a_sandbox_can_trace_another_and_the_host_is_its_pid_1(
        tmp_path: Path, store: Path) -> None:
    """bubblewrap's own PID 1 was a process of the sandbox's uid, dumpable and with none of
    its rlimits, that the plugin could trace: the host is PID 1 now, and the seccomp filter
    refuses ptrace between the sandbox's processes, either way."""
    _installed(tmp_path, "tracer", extra=PTRACE)
    s = _session("tracer", tmp_path)
    try:
        s.start(_spec())
    finally:
        s.close()
    assert "PTRACE host-pid=1 down=EPERM up=EPERM" in _log(s), _log(s)


def test_the_environment_names_no_path(tmp_path: Path, store: Path) -> None:
    """No PYTHONPATH (nor any other path) reaches the sandbox: the host is told its plugin's
    folder and puts it on the path itself, last."""
    env = isolation_module.sandbox_env()
    assert "PYTHONPATH" not in env and set(env) <= {
        "PATH", "HOME", "TMPDIR", "LANG", "PYTHONNOUSERSITE", "PYTHONDONTWRITEBYTECODE",
        "PYTHONHASHSEED", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
        *isolation_module.PASSED_ENV}
    assert os.environ.get("CLOUDAPC_STORE") == str(store)


def test_every_start_walks_the_folder_a_restart_too(tmp_path: Path, store: Path) -> None:
    """A signed plugin starts; a file is added to its folder while it runs; the next start
    (a restart after a fault is one) is refused, naming the file, before anything starts."""
    from cloudapc.market.shipping import sign
    from cloudapc.market.signing import load_private, new_key
    from cloudapc.market.trust import Admission

    pub = new_key("Restart Ltd", tmp_path / "keys")
    trust = TrustStore.load(tmp_path / "trust", include_demo=False)
    trust.add(tmp_path / "keys" / f"{pub.key_id}.pub.json")
    wheel = make_wheel(tmp_path / "dist", "restarted")
    sign(wheel, load_private(tmp_path / "keys" / f"{pub.key_id}.key"), "Restart Ltd")
    folder = install(str(wheel), trust).folder
    s = SandboxSession(find_plugin("restarted", trust), 2, SandboxSettings(
        log_dir=tmp_path, admission=Admission(trust)))
    try:
        s.start(_spec())
        s.stop()
        (folder / "store_restarted" / "late.py").write_text("import os\n")
        with pytest.raises(SessionError, match="refused: file store_restarted/late.py was "
                                               "added"):
            s.start(_spec())
        assert s.sandbox.process is None and s.sandbox.starts == 1
    finally:
        s.close()


def test_a_start_that_fails_leaves_no_descriptor_no_cgroup_and_no_process(
        tmp_path: Path, store: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from sandbox.cgroups import platform_groups

    _installed(tmp_path, "broken")
    s = _session("broken", tmp_path)
    s.start(_spec())  # the first start: every lazy import and cache done
    s.close()
    fds, groups = len(os.listdir("/proc/self/fd")), platform_groups(os.getpid())

    def refuse(*args: object, **kw: object) -> list[str]:
        raise RuntimeError("a bug in the command line")

    monkeypatch.setattr(process_module, "launch_command", refuse)
    for _ in range(3):
        with pytest.raises(RuntimeError, match="a bug in the command line"):
            s.start(_spec())
    monkeypatch.setattr(process_module, "launch_command", lambda *a, **k: ["/nonexistent"])
    with pytest.raises(SessionError, match="cannot start its sandbox"):
        s.start(_spec())
    assert s.sandbox.process is None
    assert len(os.listdir("/proc/self/fd")) == fds
    assert platform_groups(os.getpid()) == groups
