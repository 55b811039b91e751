"""How a command hosts and admits vendors, from its flags, and what it says of it: the sandbox
settings (``compete``, ``compete --predict``, ``serve``), the isolation that does not hold, who
was not run and why, how the vendors ran."""

from __future__ import annotations

import argparse

from rich.console import Console
from rich.markup import escape

from cloudapc.cli.common import trust_store
from cloudapc.market import SandboxSettings
from cloudapc.market.isolation import isolation
from cloudapc.market.signing import Verdict
from cloudapc.market.trust import Admission
from cloudapc.scenarios import Scenario


def sandbox_settings(args: argparse.Namespace, scenario: Scenario) -> SandboxSettings:
    """The sandboxes of ``compete`` and ``compete --predict``, from their common flags."""
    return SandboxSettings(
        require_isolation=scenario.site.require_isolation,
        allow_unisolated=args.allow_unisolated, log_dir=args.log_dir,
        admission=Admission(trust_store(args), allow_unsigned=args.allow_unsigned))


def print_isolation(err: Console, args: argparse.Namespace, scenario: Scenario) -> None:
    """Refuse in one line where vendors cannot be isolated (fail closed), or say at the start
    what does not hold around their sandboxes (docs/sandbox.md)."""
    if args.in_process:
        return
    for line in isolation(sandbox_settings(args, scenario)).warnings():
        err.print(f"[bold yellow]{escape(line)}[/]")


def print_admission(out: Console, refused: dict[str, str], signatures: dict[str, Verdict],
                    skipped_conformance: bool) -> None:
    """Who was not run and why, who ran unsigned, and whether the kit was skipped."""
    for name, why in refused.items():
        out.print(f"[bold red]not run[/]: {escape(name)}: {escape(why)}")
    for name, v in signatures.items():
        if v.status == "unsigned" and name not in refused:
            out.print(f"[bold yellow]UNSIGNED[/] (--allow-unsigned): {escape(name)}")
    if skipped_conformance:
        out.print("[bold yellow]NOT CHECKED[/] (--skip-conformance): vendors admitted without "
                  "the conformance kit")


def print_hosting(out: Console, hosting: dict[str, str]) -> None:
    """How the vendors ran, anything short of fully isolated marked."""
    hosted = sorted(set(hosting.values()) - {"site"})
    marks = {"in-process": "[bold red](DEBUG: not sandboxed)[/]",
             "unisolated": "[bold red](DEVELOPMENT, --allow-unisolated: no bubblewrap)[/]",
             "rlimits-only": "[bold yellow](no cgroup: wall-clock budget, rlimits only)[/]"}
    out.print(f"vendors ran {', '.join(hosted) or 'nowhere'}"
              + "".join(f"  {marks[h]}" for h in hosted if h in marks))
