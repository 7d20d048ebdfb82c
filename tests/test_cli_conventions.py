"""One convention on every verb: ``-o/--out``, ``--json``, ``-q`` and ``-v`` (docs/cli.md)."""

from __future__ import annotations

import json
from pathlib import Path

import click
import pytest
from helpers import run_cli, short_scenario

from platoon.tools.cli import COMMANDS, cli

#: Verbs that write a file or a directory, so take ``-o/--out``.
WRITERS = {
    "run",
    "world",
    "record",
    "plot",
    "rerun",
    "export",
    "sweep",
    "bench",
    "check",
    "recover",
    "report",
}
#: Verbs that serve a bus until the run ends: they report as status lines, not a result.
SERVERS = {"world", "agent"}
#: Verbs whose output is more than one final line (tables, lists), so ``-q`` means something.
VERBOSE_OUTPUT = {"run", "rerun", "sweep", "bench", "check"}


def _options(verb: str) -> dict[str, click.Option]:
    command = cli.get_command(click.Context(cli), verb)
    assert command is not None, verb
    return {name: p for p in command.params if isinstance(p, click.Option) for name in p.opts}


@pytest.mark.parametrize("verb", sorted(COMMANDS))
def test_every_verb_follows_the_convention(verb: str) -> None:
    opts = _options(verb)
    assert "-v" in opts and "--verbose" in opts, verb
    if verb in WRITERS:
        assert "-o" in opts and "--out" in opts, verb
        assert opts["-o"] is opts["--out"], verb
    if verb not in SERVERS:
        assert "--json" in opts, verb
    if verb in VERBOSE_OUTPUT:
        assert "-q" in opts and "--quiet" in opts, verb


def test_run_json_is_one_object_with_the_summary(tmp_path: Path) -> None:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 2.0)
    out = tmp_path / "o"
    res = run_cli(
        "run",
        "--allow-not-verified",
        str(path),
        "--in-process",
        "--no-plots",
        "-o",
        str(out),
        "--json",
    )
    assert res.returncode == 0, res.stderr
    (line,) = res.stdout.splitlines()
    summary = json.loads(line)
    assert summary == json.loads((out / "summary.json").read_text())
    assert set(summary["robots"]) == {"leader", "f1", "f2"}


def test_result_verbs_print_one_json_object(recorded_case2: Path, tmp_path: Path) -> None:
    log = recorded_case2 / "session.mcap"
    cases = {
        "info": ("info", str(log), "--json"),
        "plot": ("plot", str(log), "-o", str(tmp_path / "plots"), "--json"),
        "export": ("export", str(log), "--format", "csv", "-o", str(tmp_path / "csv"), "--json"),
        "design": ("design", "--method", "decay", "--alpha", "0.04", "--json"),
        "certs": ("certs", str(tmp_path / "secrets"), "--robot", "f1", "--json"),
    }
    printed = {}
    for verb, args in cases.items():
        res = run_cli(*args)
        assert res.returncode == 0, (verb, res.stderr)
        lines = res.stdout.splitlines()
        assert len(lines) == 1, (verb, res.stdout)
        printed[verb] = json.loads(lines[0])
    assert printed["info"]["run"] and printed["plot"]["figures"]
    assert printed["export"]["messages"] > 0 and printed["design"]["certificate"]["certified"]
    assert "f1" in printed["certs"]["identities"]
