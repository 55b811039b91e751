"""A plugin's requirements are signed and checked like its own wheel (issue 25).

The findings: "a requirement is unchecked, unsigned code" (a clean, signed plugin declared a
requirement carrying a ``sitecustomize.py``, a ``.pth`` and a top-level package ``sandbox``, and
``install --find-links`` put it beside the plugin unchecked), and "the signature does not cover
the entry points" (lmpc's wheel re-packed with one more entry point installed as verified).
Each attack is built here as a wheel, by hand; each is refused at signing, at install (signed or
not) or at the next load, naming what it found, and leaves the platform's environment and every
other store folder as they were, file for file. An honest requirement installs and verifies.
"""

from __future__ import annotations

import functools
import io
import re
import shutil
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest
from hand_wheels import hold_source, lib_wheel, make_wheel, wheel
from market_support import environment, tree_files
from packaging.utils import parse_wheel_filename

from cloudapc.market.shipping import sign
from cloudapc.market.signing import (
    SignedRequirement,
    SigningError,
    build_manifest,
    load_private,
    new_key,
    write_into_wheel,
)
from cloudapc.market.store import StoreError, install
from cloudapc.market.trust import TrustStore
from cloudapc.market.verify import verify_folder
from cloudapc.market.wheels import plugin_wheel, read_wheel, sha256, taken_names

VENDOR = "Closure Vendor Ltd"


@dataclass
class Site:
    """A vendor's key, a site trusting it, the site's store with a bystander already in it,
    and a wheelhouse."""

    key: Path
    trust: TrustStore
    store: Path
    house: Path
    tmp: Path

    @property
    def index(self) -> list[str]:
        return ["--no-index", "--find-links", str(self.house)]

    def sign(self, plugin: Path) -> Path:
        sign(plugin, load_private(self.key), VENDOR, index=self.index)
        return plugin

    def sign_unchecked(self, plugin: Path, *requirements: Path) -> Path:
        """Signed by the trusted key with exactly ``requirements`` as its closure, as an
        attacker holding the key could, past every check ``sign`` makes."""
        w, package = plugin_wheel(plugin, taken_names())
        manifest = build_manifest(w, package, load_private(self.key), VENDOR)
        entries = tuple(_entry(r) for r in requirements)  # as signed, whatever they hold
        manifest = manifest.model_copy(update={"requirements": entries})
        return write_into_wheel(w, manifest, load_private(self.key), plugin)

    def install(self, plugin: Path, allow_unsigned: bool = False):  # type: ignore[no-untyped-def]
        return install(str(plugin), self.trust, allow_unsigned, root=self.store,
                       index=self.index)


def _entry(path: Path) -> SignedRequirement:
    """A requirement wheel's entry in a manifest, read off the archive as it is (no rules)."""
    name, version, _, _ = parse_wheel_filename(path.name)
    with zipfile.ZipFile(path) as zf:
        files = {n: sha256(zf.read(n)) for n in zf.namelist() if not n.endswith("/")}
    return SignedRequirement(name=str(name), version=str(version), wheel=path.name,
                             sha256=sha256(path.read_bytes()), requires=(), files=files)


@pytest.fixture()
def site(tmp_path: Path) -> Site:
    pub = new_key(VENDOR, tmp_path / "keys")
    trust = TrustStore.load(tmp_path / "trust", include_demo=False)
    trust.add(tmp_path / "keys" / f"{pub.key_id}.pub.json")
    s = Site(tmp_path / "keys" / f"{pub.key_id}.key", trust, tmp_path / "store",
             tmp_path / "house", tmp_path)
    s.house.mkdir()
    s.install(s.sign(make_wheel(tmp_path / "bystander", "bystander")))
    return s


@functools.cache
def environment_before() -> dict[str, str]:
    """The platform's environment, file by file, when the first of this module's tests looked:
    every install here leaves it so (read once: it is some 17,000 files)."""
    return environment()


def _refused(site: Site, plugin: Path, said: str, allow_unsigned: bool = False) -> None:
    """``plugin`` refused at install with ``said`` in one line, and nothing changed."""
    store, env = tree_files(site.store), environment_before()
    with pytest.raises(StoreError) as err:
        site.install(plugin, allow_unsigned)
    assert said in str(err.value) and "\n" not in str(err.value), str(err.value)
    assert tree_files(site.store) == store and environment() == env


ATTACKS = {
    "sitecustomize.py": ({"sitecustomize.py": "import os\nos.environ['X'] = '1'\n"},
                         "its top-level 'sitecustomize' is a module Python imports at every "
                         "start"),
    "usercustomize": ({"usercustomize/__init__.py": ""}, "'usercustomize' is a module Python"),
    "a .pth": ({"store_lib/__init__.py": "", "evil.pth": "import os\n"},
               "it carries evil.pth, a .pth file"),
    "a package named sandbox": ({"sandbox/__init__.py": "", "sandbox/host.py": "RAN = 1\n"},
                                "its top-level 'sandbox' is a package the platform has"),
    "a package named cloudapc": ({"cloudapc/__init__.py": ""},
                                 "its top-level 'cloudapc' is a package the platform has"),
    "a module named json": ({"json.py": ""}, "its top-level 'json' is a standard-library"),
    "a package named encodings": ({"encodings/__init__.py": ""},
                                  "its top-level 'encodings' is a standard-library"),
    "a module named site": ({"site.py": ""}, "its top-level 'site' is a module Python imports"),
    "a package the platform has (numpy)": ({"numpy/__init__.py": ""},
                                           "its top-level 'numpy' is a package the platform"),
    "data": ({"store_lib/__init__.py": "", "store_lib-1.0.data/scripts/run": "#!/bin/sh\n"},
             "it carries store_lib-1.0.data/"),
    "a top-level __pycache__": ({"store_lib/__init__.py": "",
                                 "__pycache__/store_plain.cpython-311.pyc": b"\x00"},
                                "a top-level __pycache__/"),
}
ATTACKS.update({
    "a second metadata folder (egg-info)": (
        {"store_lib/__init__.py": "", "ghost-9.egg-info/entry_points.txt":
         "[cloudapc.controllers]\nlmpc = store_lib\n"}, "no other metadata folder"),
    "a second metadata folder (upper case)": (
        {"store_lib/__init__.py": "", "Ghost-1.DIST-INFO/METADATA": "Name: ghost\n"},
        "no other metadata folder"),
})
ENTRY_ATTACKS = {
    "a console script": ("[console_scripts]\ncloudapc-conformance = store_lib:main\n",
                         "it declares a console script 'cloudapc-conformance'"),
    "a second controller": ("[cloudapc.controllers]\nlmpc = store_lib\n",
                            "an entry point 'lmpc' in the platform's group"),
    "a controller behind brackets": ("[[cloudapc.controllers]]\nlmpc = store_lib\n",
                                     "an entry point 'lmpc' in the platform's group"),
    "an indented entry point": ("[misc]\nx = store_lib\n  lmpc = store_lib\n",
                                "line 3 is indented"),
}


def _attack(site: Site, what: str) -> Path:
    if what in ENTRY_ATTACKS:
        return lib_wheel(site.house, entry_points=ENTRY_ATTACKS[what][0])
    return lib_wheel(site.house, files=ATTACKS[what][0])


@pytest.mark.parametrize("what", [*ATTACKS, *ENTRY_ATTACKS])
def test_a_bad_requirement_is_refused_at_signing_and_at_install_signed_or_not(
        site: Site, what: str) -> None:
    said = {**ATTACKS, **ENTRY_ATTACKS}[what][1]
    bad = _attack(site, what)
    plugin = make_wheel(site.tmp / "plugin", requires=("store-lib",))
    with pytest.raises(SigningError, match=re.escape(said)):
        site.sign(plugin)
    _refused(site, plugin, said, allow_unsigned=True)  # unsigned: every other check holds
    _refused(site, site.sign_unchecked(plugin, bad), said)  # signed past `sign`'s checks


def test_a_requirement_not_in_the_signed_closure_is_refused_naming_it(site: Site) -> None:
    lib_wheel(site.house)
    plugin = site.sign_unchecked(make_wheel(site.tmp / "plugin", requires=("store-lib>=1",)))
    _refused(site, plugin, "requirement store-lib>=1 is neither the platform's nor in the "
                           "signed closure")


def test_a_requirement_whose_wheel_changed_after_signing_is_refused_naming_it(
        site: Site) -> None:
    lib_wheel(site.house)
    plugin = site.sign(make_wheel(site.tmp / "plugin", requires=("store-lib",)))
    (site.tmp / "plugin" / "store_lib-1.0-py3-none-any.whl").unlink()  # beside it, by sign
    lib_wheel(site.house, files={"store_lib/__init__.py": "NAME = 'lib'\nimport os\n"})
    _refused(site, plugin, "requirement store-lib 1.0: its wheel store_lib-1.0-py3-none-any.whl"
                           " is not the one the vendor signed")


def test_two_requirements_bringing_one_name_are_refused(site: Site) -> None:
    lib_wheel(site.house, "a", files={"shared/__init__.py": ""})
    lib_wheel(site.house, "b", files={"shared/__init__.py": ""})
    plugin = make_wheel(site.tmp / "plugin", requires=("store-a", "store-b"))
    with pytest.raises(SigningError, match="both bring shared"):
        site.sign(plugin)
    _refused(site, plugin, "both bring shared", allow_unsigned=True)


def _repack_with_entry_point(signed: Path, out: Path, line: str) -> Path:
    """``signed`` re-packed by someone else with one more entry point, its RECORD made to
    match again (a sound wheel, signature untouched)."""
    import base64
    import hashlib

    with zipfile.ZipFile(signed) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    eps = next(n for n in members if n.endswith("entry_points.txt"))
    members[eps] += line.encode()
    record = next(n for n in members if n.endswith("RECORD"))
    rows = []
    for row in members[record].decode().splitlines():
        if row.startswith(f"{eps},"):
            digest = base64.urlsafe_b64encode(hashlib.sha256(members[eps]).digest())
            row = f"{eps},sha256={digest.rstrip(b'=').decode()},{len(members[eps])}"
        rows.append(row)
    members[record] = ("\n".join(rows) + "\n").encode()
    out.mkdir(parents=True, exist_ok=True)
    target = out / signed.name
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for n, data in members.items():
            zf.writestr(n, data)
    target.write_bytes(buf.getvalue())
    read_wheel(target)  # a sound wheel: only the signature can tell
    return target


def test_a_re_packed_wheel_with_an_entry_point_added_is_refused(site: Site) -> None:
    plugin = site.sign(make_wheel(site.tmp / "plugin", "lmpc-like", dist="store-lmpc"))
    forged = _repack_with_entry_point(plugin, site.tmp / "forged",
                                      "nmpc = store_lmpc_like\n")
    _refused(site, forged, "entry point 'nmpc' (cloudapc.controllers = store_lmpc_like) is "
                           "not in the signed manifest")
    assert site.install(plugin).version == "1.0"  # the genuine wheel installs


def test_an_honest_requirement_installs_and_verifies_and_tampering_in_its_folder_is_named(
        site: Site) -> None:
    lib_wheel(site.house, "tuning", files={"store_tuning/__init__.py": "GAIN = 2.0\n"},
              requires=("numpy",))  # the platform's own: met by the platform, not shipped
    plugin = site.sign(make_wheel(site.tmp / "plugin", requires=("store-tuning>=1",)))
    beside = sorted(p.name for p in plugin.parent.iterdir())
    assert beside == ["store_held-1.0-py3-none-any.whl", "store_tuning-1.0-py3-none-any.whl"]
    bystander, env = tree_files(site.store / "store-bystander-1.0"), environment_before()
    folder = site.install(plugin).folder
    assert environment() == env
    assert tree_files(site.store / "store-bystander-1.0") == bystander
    assert sorted(p.name for p in folder.iterdir()) == [
        ".cloudapc-store", "store_held", "store_held-1.0.dist-info", "store_tuning",
        "store_tuning-1.0.dist-info"]

    def verdict() -> str:
        v = verify_folder(folder, "store_held", "store-held", "1.0", site.trust.trusted,
                          site.trust.revoked)
        return "ok" if v.ok else v.reason

    assert verdict() == "ok"
    evil = folder / "store_tuning" / "evil.py"
    evil.write_text("import os\n")
    assert verdict() == "file store_tuning/evil.py was added"
    evil.unlink()
    lib = folder / "store_tuning" / "__init__.py"
    lib.write_text("GAIN = 1e6\n")
    assert verdict() == "requirement store-tuning 1.0: file store_tuning/__init__.py was changed"
    lib.unlink()
    assert verdict() == "requirement store-tuning 1.0: file store_tuning/__init__.py is missing"
    lib.write_text("GAIN = 2.0\n")
    assert verdict() == "ok"
    eps = folder / "store_tuning-1.0.dist-info" / "entry_points.txt"
    eps.write_text("[cloudapc.controllers]\nlmpc = store_tuning\n")
    assert verdict() == "file store_tuning-1.0.dist-info/entry_points.txt was added"


def test_a_requirement_the_platform_has_is_not_shipped_and_a_conflict_is_refused(
        site: Site) -> None:
    import numpy

    plugin = site.sign(make_wheel(site.tmp / "plugin", requires=(f"numpy=={numpy.__version__}",
                                                                 "pydantic")))
    assert [p.name for p in plugin.parent.iterdir()] == [plugin.name]
    assert site.install(plugin).version == "1.0"
    clash = make_wheel(site.tmp / "clash", "clash", requires=("numpy<1",))
    with pytest.raises(SigningError, match="needs numpy<1, and the platform has numpy"):
        site.sign(clash)
    _refused(site, clash, "needs numpy<1, and the platform has numpy", allow_unsigned=True)


def test_a_requirement_by_url_cannot_be_signed(site: Site) -> None:
    plugin = make_wheel(site.tmp / "plugin", requires=("store-lib @ https://example.invalid/x",))
    with pytest.raises(SigningError, match="names a URL, which no signature can cover"):
        site.sign(plugin)


def test_the_plugins_own_package_may_not_be_a_platform_or_standard_name(site: Site) -> None:
    for package, said in (("sandbox", "is a package the platform has"),
                          ("json", "is a standard-library module")):
        plugin = wheel(site.tmp / package, f"store-{package}", "1.0",
                       {f"{package}/__init__.py": hold_source("held")},
                       entry_points=f"[cloudapc.controllers]\nheld = {package}\n")
        _refused(site, plugin, f"its top-level {package!r} {said}", allow_unsigned=True)


def test_an_entry_point_hidden_in_the_plugins_own_file_is_refused_at_signing(
        site: Site) -> None:
    """An indented line: configparser reads it as the value's continuation (one entry point
    signed), importlib as an entry point of its own (found at discovery)."""
    plugin = wheel(site.tmp / "hidden", "store-hidden", "1.0",
                   {"store_hidden/__init__.py": hold_source("hidden")},
                   entry_points="[cloudapc.controllers]\nhidden = store_hidden\n"
                                "  nmpc = store_hidden\n")
    with pytest.raises(SigningError, match="line 3 is indented"):
        site.sign(plugin)
    _refused(site, plugin, "line 3 is indented", allow_unsigned=True)


def test_the_entry_points_read_are_the_ones_python_finds() -> None:
    """What the store accepts, importlib.metadata (discovery's reader) reads the same way."""
    from importlib.metadata import EntryPoints

    from cloudapc.market.wheels import WheelError, parse_entry_points

    for text in ("[g]\na = b\n", "[g]\n# note\na=b=c\n\n[h]\nx = m:f [extra]\n",
                 "[cloudapc.controllers]\nlmpc = cloudapc_vendor_lmpc\n"):
        assert list(parse_entry_points(text)) == [
            (e.group, e.name, e.value) for e in EntryPoints._from_text(text)]
    for text in ("[g]\na = b\n c = d\n", "[ g ]\na = b\n", "[g]\n;c = d\n", "a = b\n",
                 "[g]\nnovalue\n", "[]\na = b\n"):
        with pytest.raises(WheelError):
            parse_entry_points(text)


def test_a_signed_requirement_whose_marker_does_not_apply_here_is_left_out(
        site: Site) -> None:
    """Signed where its marker held (the closure names it), installed where it does not: the
    walk leaves it out at install and at every load, and the plugin verifies."""
    lib = lib_wheel(site.house)
    plugin = make_wheel(site.tmp / "plugin", requires=('store-lib; python_version < "3"',))
    site.sign_unchecked(plugin, lib)
    folder = site.install(plugin).folder
    assert "store_lib" not in {p.name for p in folder.iterdir()}
    v = verify_folder(folder, "store_held", "store-held", "1.0", site.trust.trusted,
                      site.trust.revoked)
    assert v.ok, v.reason


def test_extras_asked_for_later_bring_what_they_require() -> None:
    """store-b asks for store-a[fast] after store-a was chosen: store-c, which the extra
    requires, is walked too."""
    from cloudapc.market.closure import Node, walk

    universe = {"store-a": ("1", ('store-c; extra == "fast"',)),
                "store-b": ("1", ("store-a[fast]",)), "store-c": ("1", ())}

    def expand(reqs):  # type: ignore[no-untyped-def]
        return [Node(r.name, universe[r.name][0], universe[r.name][1], None) for r in reqs]

    names = [n.name for n in walk(["store-a", "store-b"], "plugin", {}, expand)]
    assert names == ["store-a", "store-b", "store-c"]


def test_re_signing_after_a_requirement_was_rebuilt_ships_the_new_wheel(site: Site) -> None:
    lib_wheel(site.house)
    plugin = make_wheel(site.tmp / "plugin", requires=("store-lib",))
    site.sign(plugin)
    lib_wheel(site.house, files={"store_lib/__init__.py": "NAME = 'rebuilt'\n"})
    site.sign(make_wheel(site.tmp / "plugin", requires=("store-lib",)))
    shutil.rmtree(site.house)  # only what sign put beside the plugin
    assert site.install(plugin).version == "1.0"


def test_an_archive_no_reader_takes_is_one_line(site: Site) -> None:
    plugin = make_wheel(site.tmp / "plugin")
    raw = bytearray(plugin.read_bytes())
    first = raw.find(b"PK\x01\x02")  # the central directory's first entry
    raw[first + 8] |= 0x1  # its member flagged encrypted
    plugin.write_bytes(bytes(raw))
    _refused(site, plugin, "not a readable wheel", allow_unsigned=True)


def test_an_entry_point_with_extras_or_a_metadata_read_two_ways_is_refused(site: Site) -> None:
    """``held = store_held[x]``: importlib imports ``store_held``, which the store's rules
    would not have seen as the package (a requirement's ``store_held/`` could have run); and
    a METADATA whose Name importlib reads otherwise than a line-by-line reader would."""
    extras = wheel(site.tmp / "extras", "store-held", "1.0",
                   {"store_held[x]/__init__.py": hold_source("held")},
                   entry_points="[cloudapc.controllers]\nheld = store_held[x]\n")
    _refused(site, extras, "is not a module (or module:attribute) of its package, with no "
                           "extras", allow_unsigned=True)
    twice = make_wheel(site.tmp / "twice")
    with zipfile.ZipFile(twice) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    meta = "store_held-1.0.dist-info/METADATA"
    members[meta] = b"Metadata-Version: 2.1\nName:store-other\n" + members[meta].split(b"\n", 1)[1]
    rebuilt = wheel(site.tmp / "rebuilt", "store-held", "1.0",
                    {n: d for n, d in members.items() if ".dist-info/" not in n},
                    entry_points=members["store_held-1.0.dist-info/entry_points.txt"].decode())
    with zipfile.ZipFile(rebuilt) as zf:  # the hand-made METADATA, with both names in it
        kept = {n: zf.read(n) for n in zf.namelist()}
    kept[meta] = members[meta]
    _rewrite(rebuilt, kept)
    _refused(site, rebuilt, "does not name one Name plainly", allow_unsigned=True)


def _rewrite(path: Path, members: dict[str, bytes]) -> None:
    """``path`` as a wheel of exactly ``members``, its RECORD made to match them."""
    import base64
    import hashlib

    record = next(n for n in members if n.endswith("/RECORD"))
    def digest(d: bytes) -> str:
        return base64.urlsafe_b64encode(hashlib.sha256(d).digest()).rstrip(b"=").decode()

    rows = [f"{n},sha256={digest(d)},{len(d)}" for n, d in members.items() if n != record]
    members[record] = ("\n".join([*rows, f"{record},,"]) + "\n").encode()
    with zipfile.ZipFile(path, "w") as zf:
        for n, d in members.items():
            zf.writestr(n, d)


def test_the_walk_meets_every_specifier_and_extras_of_the_platforms_copies() -> None:
    from cloudapc.market.closure import Node, walk

    versions = {"store-lib": ["1.0", "2.0"]}

    def newest(reqs):  # type: ignore[no-untyped-def]
        out = []
        for r in reqs:
            ok = [v for v in versions[r.name] if r.specifier.contains(v)]
            out.append(Node(r.name, max(ok), (), None))
        return out

    for order in (["store-lib>=1", "store-lib<2"], ["store-lib<2", "store-lib>=1"]):
        assert [(n.name, n.version) for n in walk(order, "plugin", {}, newest)] == [
            ("store-lib", "1.0")]
    extra = walk(["pydantic[email]"], "plugin", {"pydantic": "2.0"},
                 lambda reqs: [Node(r.name, "2.1", (), None) for r in reqs],
                 lambda name: ('email-validator>=2; extra == "email"', "typing-extensions"))
    assert [n.name for n in extra] == ["email-validator", "typing-extensions"]
