"""``platoon fault --run ID ...``: add, list, remove or clear link faults on a running world."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import click

from platoon.protocol.errors import ScenarioError
from platoon.protocol.faults import (
    FAULT_NAME_PATTERN,
    KIND_ALIASES,
    LINK_KINDS,
    LINKS,
    NETEM_UNSUPPORTED,
    netem_unsupported,
    parse_duration,
)
from platoon.protocol.keys import check_run_id
from platoon.protocol.scenario import parse_fault
from platoon.tools.bus.endpoints import default_endpoint
from platoon.tools.commands.options import (
    connect_option,
    emit,
    json_option,
    secure_option,
    setup_logging,
    verbose_option,
)
from platoon.tools.exits import EXIT_BAD_INPUT, exit_on_error, fail

__all__ = ["command"]

#: netem-style options that give a kind and its probability at once (netem ``loss P``,
#: ``duplicate P``): option → (kind, field).
NETEM_OPTIONS: dict[str, tuple[str, str]] = {"loss": ("drop", "p"), "duplicate": ("duplicate", "p")}


def _unsupported_options(f: Any) -> Any:
    """netem's options that we do not model, hidden: given, they are refused by name."""
    for name in NETEM_UNSUPPORTED:
        if name == "ecn":
            f = click.option(f"--{name}", f"netem_{name}", is_flag=True, hidden=True)(f)
        else:
            f = click.option(f"--{name}", f"netem_{name}", default=None, hidden=True)(f)
    return f


@click.command("fault")
@click.option("--run", "run_id", required=True, help="Run id of the running world.")
@connect_option
@secure_option
@click.option("--robot", default=None, help="Robot id, or '*' for every robot.")
@click.option("--link", type=click.Choice(LINKS), default=None, help="Which direction.")
@click.option(
    "--kind",
    type=click.Choice(LINK_KINDS + tuple(KIND_ALIASES)),
    default=None,
    help="The fault kind ('loss' is netem's name of drop).",
)
@click.option(
    "--name", "name", default=None, metavar="NAME", help="Name the fault [default: generated]."
)
@click.option(
    "--p", "p", default=None, metavar="P", help="Probability: 0.02 or 2% (drop, burst, ...)."
)
@click.option("--r", "r", default=None, metavar="P", help="burst: bad -> good probability.")
@click.option("--one-minus-h", default=None, metavar="P", help="burst: loss in the bad state.")
@click.option("--one-minus-k", default=None, metavar="P", help="burst: loss in the good state.")
@click.option("--loss", default=None, metavar="P", help="netem's loss P: --kind drop --p P.")
@click.option(
    "--duplicate", default=None, metavar="P", help="netem's duplicate P: --kind duplicate --p P."
)
@click.option(
    "--delay",
    default=None,
    metavar="TIME",
    help="delay: latency, s or 30ms (implies --kind delay).",
)
@click.option("--jitter", default=None, metavar="TIME", help="delay: jitter, s or 5ms.")
@click.option(
    "--distribution", default=None, metavar="uniform|normal", help="delay: the jitter's law."
)
@click.option("--lag", default=None, metavar="TIME", help="reorder: hold-back, s or 30ms.")
@click.option("--mode", type=click.Choice(["nan", "bias"]), default=None, help="corrupt mode.")
@click.option("--field", "field_name", default=None, help="corrupt: the field hit.")
@click.option("--bias", type=float, default=None, help="corrupt: the bias added.")
@click.option(
    "--after", default=None, metavar="TIME", help="Start this long from now, s or 500ms [0]."
)
@click.option(
    "--for", "duration", default=None, metavar="TIME", help="How long it lasts, s or 500ms."
)
@click.option("--list", "list_", is_flag=True, help="List the faults the world has.")
@click.option("--remove", "remove", default=None, metavar="NAME", help="End the fault NAME.")
@click.option("--clear", is_flag=True, help="End every fault on the selected links now.")
@_unsupported_options
@json_option
@verbose_option
def command(
    run_id: str,
    connect: tuple[str, ...],
    secure: Path | None,
    robot: str | None,
    link: str | None,
    kind: str | None,
    name: str | None,
    after: str | None,
    duration: str | None,
    list_: bool,
    remove: str | None,
    clear: bool,
    as_json: bool,
    verbose: bool,
    **params: Any,
) -> None:
    """Add a link fault to run --run's world, live; or --list, --remove or --clear faults.

    Times take netem's units (30ms, 1.5s, 250us; a plain number is seconds) and
    probabilities a percentage (2%; a plain number is a fraction).

    \b
    Examples:
      platoon fault --run demo --robot f1 --link cmd --loss 2% --for 10s --name lossy
      platoon fault --run demo --robot '*' --link meas --delay 30ms --jitter 5ms
      platoon fault --run demo --robot f1 --link cmd --kind drop --p 0.3
      platoon fault --run demo --list
      platoon fault --run demo --remove lossy
      platoon fault --run demo --clear
    """
    from platoon.tools.bus.config import client_config
    from platoon.tools.bus.live_faults import FaultRequestError, list_faults, request_fault
    from platoon.tools.bus.security import OPERATOR

    setup_logging(verbose)
    netem = {n[len("netem_") :]: params.pop(n) for n in list(params) if n.startswith("netem_")}
    given = {n: v for n, v in params.items() if v is not None}
    with exit_on_error():  # a bad fault's message names its field or option
        check_run_id(run_id)
        for option, value in netem.items():
            if value is not None and value is not False:
                raise ScenarioError(f"fault: --{option}: {netem_unsupported(option)}")
        if remove is not None and not re.fullmatch(FAULT_NAME_PATTERN, remove):
            raise ScenarioError(
                f"fault: --remove: must match {FAULT_NAME_PATTERN}, got {remove[:80]!r}"
            )
        chosen = (("list", list_), ("remove", remove is not None), ("clear", clear))
        ops = [op for op, on in chosen if on]
        if len(ops) > 1:
            raise click.UsageError(f"fault: --{ops[0]} and --{ops[1]}: give one of them")
        op = ops[0] if ops else "add"
        window = after is not None or duration is not None
        spec: dict[str, Any] | None = None
        if op in ("list", "remove"):
            if kind is not None or given or window or robot or link or name:
                raise click.UsageError(f"fault: --{op} takes no other fault option")
        elif op == "clear":
            if kind is not None or given or window or name is not None:
                raise click.UsageError("fault: --clear takes only --robot and --link")
        else:
            spec = _fault_spec(robot, link, kind, name, after, duration, given)
    with exit_on_error("fault: "):
        conf = client_config(
            list(connect) or [default_endpoint(secure)], secure=secure, identity=OPERATOR
        )
        try:
            if op == "list":
                k, faults = list_faults(conf, run_id)
            else:
                detail = request_fault(
                    conf,
                    run_id,
                    op,
                    spec,
                    robot if op == "clear" else None,
                    link if op == "clear" else None,
                    remove,
                )
        except FaultRequestError as exc:
            fail(f"fault: the world refused: {exc}", EXIT_BAD_INPUT)
    if op == "list":
        lines = [f"platoon-fault {run_id}: {len(faults)} fault(s) at tick {k}"]
        lines += _listing(faults) if faults else []
        emit({"run": run_id, "op": op, "k": k, "faults": faults}, "\n".join(lines), as_json=as_json)
        return
    result: dict[str, Any] = {"run": run_id, "op": op, "detail": detail}
    if op == "add":
        result["name"] = detail.split(": ", 1)[0]  # names hold no ':' or space
    elif op == "remove":
        result["name"] = remove
    emit(result, f"platoon-fault {run_id}: {detail}", as_json=as_json)


def _fault_spec(
    robot: str | None,
    link: str | None,
    kind: str | None,
    name: str | None,
    after: str | None,
    duration: str | None,
    given: dict[str, Any],
) -> dict[str, Any]:
    """The ``[[fault]]`` table of an ``add``, validated by the scenario's schema."""
    from platoon.tools.bus.live_faults import FAULT_OPTION_FIELDS

    if kind is not None:
        kind = KIND_ALIASES.get(kind, kind)
    # Which option gives which field, to name the option in an error.
    origin = {"robot": "--robot", "link": "--link", "kind": "--kind", "name": "--name"}
    origin.update({f: _flag(o) for o, f in FAULT_OPTION_FIELDS.items()})
    fields: dict[str, Any] = {}
    shortcuts = [option for option in given if option in NETEM_OPTIONS]
    if len(shortcuts) > 1:
        raise click.UsageError(
            f"fault: --{shortcuts[0]} and --{shortcuts[1]} are two faults: one per request"
        )
    for option, value in given.items():
        if option in NETEM_OPTIONS:
            implied, fname = NETEM_OPTIONS[option]
            if kind is not None and kind != implied:
                raise click.UsageError(
                    f"fault: --{option} gives {implied}'s {fname}: not with --kind {kind}"
                )
            if fname in given:
                raise click.UsageError(f"fault: --{option} and --{fname} both give {fname}")
            kind = implied
        else:
            fname = FAULT_OPTION_FIELDS[option]
        fields[fname] = value
        origin[fname] = _flag(option)
    if kind is None and "delay" in fields:
        kind = "delay"  # netem's delay TIME [JITTER] needs no kind either
    if kind is None or link is None or robot is None:
        raise click.UsageError(
            "fault: a fault needs --robot, --link and --kind (or --loss, --delay, "
            "--duplicate), or one of --list, --remove, --clear"
        )
    start = _duration("--after", after) if after is not None else 0.0
    spec: dict[str, Any] = {"link": link, "robot": robot, "kind": kind, "start": start}
    if duration is not None:
        spec["end"] = start + _duration("--for", duration, positive=True)
    if name is not None:
        spec["name"] = name
    spec.update(fields)
    try:
        parsed = parse_fault(spec, "fault")  # the same validation as a [[fault]] table
    except ScenarioError as exc:
        field, _, rest = str(exc).removeprefix("fault: ").partition(": ")
        if field in origin and rest:
            raise ScenarioError(f"fault: {origin[field]}: {rest}") from None
        raise
    # Sent as the schema read it: plain seconds and fractions, our kind names.
    return parsed.model_dump(exclude_none=True)


def _flag(option: str) -> str:
    """The command-line flag of the parameter ``option``."""
    return "--" + ("field" if option == "field_name" else option.replace("_", "-"))


def _duration(option: str, value: str, *, positive: bool = False) -> float:
    try:
        return parse_duration(value, positive=positive)
    except ScenarioError as exc:
        raise ScenarioError(f"fault: {option}: {exc}") from None


def _listing(faults: list[dict[str, Any]]) -> list[str]:
    """``--list``'s table: name, kind, links, parameters, window in ticks, state."""
    rows = [["name", "kind", "links", "params", "ticks", "state"]]
    for f in faults:
        params = " ".join(f"{k}={v}" for k, v in f["params"].items())
        end = "end" if f["end_tick"] is None else f["end_tick"]
        window = f"{f['start_tick']}-{end}"
        rows.append([f["name"], f["kind"], ",".join(f["links"]), params or "-", window, f["state"]])
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    return [
        "  " + "  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip()
        for row in rows
    ]
