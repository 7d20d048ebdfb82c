"""``report.html``: one self-contained page with a run's verdict, checks, figures and events.

:func:`render` builds the page from a :class:`RunRecord`: the summary, the trajectory
and, where the run left them, the world's report (``world.json``) and the bus events.
:func:`load_dir` reads a run directory, :func:`load_log` a session log (the summary is
recomputed as ``platoon check`` does). The page needs nothing at view time: its CSS is
inline, its figures are inline SVG drawn by :mod:`platoon.tools.report.plots`, its one
script (copying the command) is inline, and a Content-Security-Policy forbids every
other load. Every string that comes from the run (robot ids, notes, event details, the
scenario's name) is HTML-escaped.

The sections, in order (docs/outputs.md, ``report.html``): the verdict and what it means,
the checks, the robots (figures and results), the timeline of faults and events, the bus
counters, and the command that runs the scenario again.
"""

from __future__ import annotations

import html
import json
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from platoon.protocol.errors import PlatoonError
from platoon.protocol.faults import WHERE_AND_WHEN
from platoon.protocol.trajectory import FALLBACK_BRAKE, FALLBACK_HOLD, Trajectory
from platoon.tools.console import fmt_value
from platoon.tools.exits import verdict_exit
from platoon.tools.verdict.records import CHECK_UNITS, Check, RobotSummary, Summary
from platoon.tools.verdict.status import (
    FAILED,
    NOT_APPLICABLE,
    NOT_EVALUATED,
    NOT_VERIFIED,
    PASSED,
    VERDICT_FAILED,
    VERDICT_PASSED,
)
from platoon.tools.verdict.verdict import MIN_COVERAGE

__all__ = [
    "REPORT_NAME",
    "ReportError",
    "RunRecord",
    "load_dir",
    "load_log",
    "render",
    "write_report",
]

#: The page's file name, beside ``summary.json``.
REPORT_NAME = "report.html"

#: Timeline rows listed at most (the rest are counted); the figure shows them all.
MAX_TIMELINE_ROWS = 300

#: Points per line in the page's figures: a figure per robot keeps the page light.
_FIGURE_POINTS = 1500

#: A bus key's prefix ``platoon/<run>/`` is left out of the tables.
_KEY_PREFIX = "platoon/"


@dataclass(frozen=True)
class RunRecord:
    """What a report is built from.

    Attributes
    ----------
    summary : Summary
        The run's summary (``summary.json``, typed).
    trajectory : Trajectory or None
        Its ``trajectory.npz``; without it the page has no figures.
    world : dict or None
        A distributed run's ``world.json`` (its events, lockstep round trips, hold).
    events : list of dict
        Bus events ``{k, kind, robot, detail}``: ``world.json``'s, or a log's.
    fault_messages : list of dict
        A log's fault messages ``{k, link, fault, action}`` (one per message a fault acted
        on); a run directory has only the counts, in the summary's ``faults["links"]``.
    source : str
        Where the record was read from, for the page's footer.
    """

    summary: Summary
    trajectory: Trajectory | None
    world: dict[str, Any] | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    fault_messages: list[dict[str, Any]] = field(default_factory=list)
    source: str = ""


class ReportError(PlatoonError, ValueError):
    """A report cannot be built from what was given (not a run directory or summary)."""


# --------------------------------------------------------------------------- loading


def load_dir(directory: Path) -> RunRecord:
    """The record of a run directory: ``summary.json``, ``trajectory.npz``, ``world.json``.

    Raises
    ------
    ReportError
        ``directory`` has no ``summary.json``, or it or ``world.json`` is not what a run
        writes.
    """
    directory = Path(directory)
    summary_path = directory / "summary.json"
    if not summary_path.is_file():
        raise ReportError(f"{directory}: no summary.json (not a run directory)")
    data = _read_json(summary_path)
    if not isinstance(data, dict) or not {"verdict", "checks", "robots"} <= data.keys():
        raise ReportError(f"{summary_path}: not a run's summary (no verdict, checks, robots)")
    try:
        summary = Summary.from_dict(data)
    except msgspec.ValidationError as exc:
        raise ReportError(f"{summary_path}: not a summary this version reads ({exc})") from None
    traj_path = directory / "trajectory.npz"
    traj = Trajectory.load(traj_path) if traj_path.is_file() else None
    world_path = directory / "world.json"
    world = _read_json(world_path) if world_path.is_file() else None
    if world is not None and not isinstance(world, dict):
        raise ReportError(f"{world_path}: not a world's report (not a JSON object)")
    events = list(world.get("events", [])) if world is not None else []
    return RunRecord(summary, traj, world, events, source=str(directory))


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ReportError(f"{path}: not JSON: {exc}") from None


def load_log(path: Path) -> RunRecord:
    """The record of a session log: its summary recomputed (``platoon check``), its events.

    Raises
    ------
    LogError
        The file is not a platoon log.
    """
    from platoon.tools.log.check import summarise_log
    from platoon.tools.log.reader import open_log
    from platoon.tools.log.session import load_run

    rec = load_run(open_log(path))
    summary = summarise_log(rec)
    events = [{"k": e.k, "kind": e.kind, "robot": e.robot, "detail": e.detail} for e in rec.events]
    faults = [{"k": f.k, "link": f.link, "fault": f.fault, "action": f.action} for f in rec.faults]
    return RunRecord(summary, rec.trajectory(), None, events, faults, source=str(path))


def write_report(
    path: Path, record: RunRecord, verdict_lines: Sequence[str], *, figures: bool = True
) -> Path:
    """Render ``record`` (:func:`render`) into ``path``; return ``path``."""
    path = Path(path)
    path.write_text(render(record, verdict_lines, figures=figures), encoding="utf-8")
    return path


# --------------------------------------------------------------------------- formatting


def _e(x: object) -> str:
    """``x`` as escaped HTML text."""
    return html.escape(str(x), quote=True)


def _num(x: Any) -> str:
    """A number for a table cell (escaped): 4 significant digits, ``—`` for none."""
    return _e(fmt_value(x))


def _table(head: Sequence[str], rows: Iterable[Sequence[str]], cls: str = "") -> str:
    """A table; ``head`` and the cells are HTML already (escape before)."""
    attr = f' class="{cls}"' if cls else ""
    out = [f"<table{attr}><thead><tr>"]
    out += [f"<th>{h}</th>" for h in head]
    out.append("</tr></thead><tbody>")
    for row in rows:
        out.append("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _short_key(key: str, run: str | None) -> str:
    prefix = f"{_KEY_PREFIX}{run}/" if run else _KEY_PREFIX
    return key[len(prefix) :] if key.startswith(prefix) else key


def _slug(verdict: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in verdict.lower())


# --------------------------------------------------------------------------- the page


def render(record: RunRecord, verdict_lines: Sequence[str], *, figures: bool = True) -> str:
    """The page of ``record``.

    Parameters
    ----------
    record : RunRecord
        The run's summary, trajectory, world report and events.
    verdict_lines : sequence of str
        :func:`platoon.tools.runner.verdict_lines` of the summary: the verdict line and,
        under it, every failed check and every reason for NOT VERIFIED.
    figures : bool
        Draw the figures (0.3 to 1 s of CPU per robot); without them the page
        says how to get them.
    """
    s = record.summary
    verdict = s.verdict
    name = s.scenario
    parts = [
        _verdict_section(s, verdict_lines),
        _checks_section(s),
        _string_section(s),
        _robots_section(record, figures),
        _timeline_section(record),
        _bus_section(record),
        _command_section(record),
    ]
    title = f"{name}: {verdict} — platoon report"
    return "".join(
        [
            '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">',
            # Nothing is loaded at view time: only the inline style, script and data URIs.
            '<meta http-equiv="Content-Security-Policy" content="default-src \'none\'; '
            "style-src 'unsafe-inline'; script-src 'unsafe-inline'; img-src data:\">",
            '<meta name="viewport" content="width=device-width, initial-scale=1">',
            f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>",
            "\n".join(parts),
            _footer(record),
            f"<script>{_SCRIPT}</script></body></html>\n",
        ]
    )


def _meaning(verdict: str) -> str:
    """What a verdict means (docs/verdicts.md), naming only that verdict."""
    from platoon.tools.verdict.verdict import MIN_COVERAGE

    share = f"{MIN_COVERAGE:.0%}"
    if verdict == VERDICT_PASSED:
        return (
            "Every robot's design claims a guarantee that the verdict certified itself, "
            f"every check was evaluated on at least {share} of the run's steps, and every "
            "one held: the laws sent exactly the commands they declare, the world measured "
            "and moved as the scenario models it, the theorems' bounds held, and so did the "
            "scenario's requirements."
        )
    if verdict == VERDICT_FAILED:
        return (
            "At least one check was evaluated and did not hold: the run violates a "
            "guarantee its design claims. The failed checks are listed below."
        )
    if verdict == NOT_VERIFIED:
        return (
            "Nothing failed, but not every claim was verified: a claim could not be "
            f"evaluated, or only on less than {share} of the run, or a robot's design "
            "claims no guarantee. The reasons are listed below."
        )
    return "This verdict is not one of the three this version knows (docs/verdicts.md)."


def _verdict_section(s: Summary, lines: Sequence[str]) -> str:
    verdict = s.verdict
    exit_note = ""
    if verdict in (VERDICT_PASSED, VERDICT_FAILED, NOT_VERIFIED):
        status = verdict_exit(verdict, allow_failed=False, allow_not_verified=False)
        exit_note = f" <code>platoon run</code> and <code>platoon check</code> exit {status}."
    mode = s.mode
    where = (
        f"recomputed from its log {_e(s.extra.get('log', ''))}"
        if mode == "log"
        else f"{_e(mode)} run, {_num(s.wall_time)} s wall"
    )
    meta = (
        f"{_e(s.scenario)} · seed {_num(s.seed)} · {_num(s.ticks)} "
        f"ticks of {_num(s.dt)} s ({_num(s.sim_time)} s) · {where}"
    )
    head, rest = (lines[0], lines[1:]) if lines else ("", [])
    items = "".join(f"<li>{_e(line.strip())}</li>" for line in rest)
    return (
        f'<section id="verdict" class="verdict v-{_slug(verdict)}">'
        f'<h1><span id="verdict-text">{_e(verdict)}</span></h1>'
        f'<p class="meta">{meta}</p>'
        f'<p class="meaning">{_e(_meaning(verdict))}{exit_note}</p>'
        f'<p class="head">{_e(head)}</p>'
        + (f'<ul class="reasons">{items}</ul>' if items else "")
        + "</section>"
    )


#: A check that held on less than MIN_COVERAGE of the run, as the page shows it.
_TOO_LITTLE = "held on too little"
_STATUS = {
    PASSED: "pass",
    FAILED: "FAIL",
    NOT_EVALUATED: "not evaluated",
    NOT_APPLICABLE: "not applicable",
    _TOO_LITTLE: "held, too little of the run",
}


def _shown_status(c: Check) -> str:
    """A check's status as the page shows it: one that held on too little of the run to
    count (coverage below MIN_COVERAGE) is not shown as a pass."""
    if c.status == PASSED and c.coverage < MIN_COVERAGE:
        return _TOO_LITTLE
    return c.status


def _checks_section(s: Summary) -> str:
    rows = []
    for c in s.checks:
        status = _shown_status(c)
        rows.append(
            (
                f'<span class="st st-{_slug(status)}">{_e(_STATUS.get(status, status))}</span>',
                _e(c.name),
                _e(c.robot),
                _num(c.value),
                _num(c.limit),
                _e(CHECK_UNITS.get(c.name, "")),
                _e(f"{c.coverage:.0%}"),
                "—" if c.at is None or status != FAILED else _e(f"{c.at:.2f} s"),
                f'<span class="note">{_e(c.note)}</span>',
            )
        )
    table = _table(
        (
            "status",
            "check",
            "robot",
            "value",
            "limit",
            "unit",
            "coverage (of the run)",
            "first failed",
            "note",
        ),
        rows,
        "checks",
    )
    return (
        '<section id="checks"><h2>Checks</h2>'
        "<p>Each check enforces <i>value ≤ limit</i> (a requirement: its robustness ≥ 0) on "
        "the steps where its hypotheses held (<i>coverage</i>, the fraction of the run); a "
        "check with no such step is not evaluated, and one that held on less than half the "
        "run does not count: neither is a pass (docs/verdicts.md).</p>"
        f"{table}</section>"
    )


def _string_section(s: Summary) -> str:
    string = s.string
    if string is None or not string.links:
        return ""
    rows = [
        (
            _e(ln.robot),
            _e(ln.follows),
            _num(ln.peak_error),
            _num(ln.peak_ratio),
            _num(ln.steady_error),
            _num(ln.steady_ratio),
            _num(string.slot_distance[ln.robot].steady),
            _num(ln.certified_gain),
            _num(ln.measured_gain),
        )
        for ln in string.links
    ]
    table = _table(
        (
            "robot",
            "follows",
            "peak ‖e_p‖ [m]",
            "peak ratio",
            "steady ‖e_p‖ [m]",
            "steady ratio",
            "slot distance [m]",
            "error gain: certified",
            "error gain: from the run",
        ),
        rows,
        "string",
    )
    return (
        '<section id="string"><h2>String stability</h2>'
        "<p>A ratio is a follower's error over its predecessor's. The first follower's is "
        "taken against the leader's <i>tracking</i> error, another quantity than a formation "
        "error and often near zero, so it can be large without anything growing. The error "
        "gain is the peak over frequency of the transfer function from the predecessor's "
        "error to the follower's: certified from the closed loop, and estimated from the "
        f"run (docs/verdicts.md). Chain: certified {_num(string.chain_certified_gain)}, "
        f"from the run {_num(string.chain_measured_gain)}.</p>"
        f"{table}</section>"
    )


def _limits(s: Summary) -> tuple[float, float]:
    return s.limits.accel, s.limits.omega


def _robots_section(record: RunRecord, figures: bool) -> str:
    s = record.summary
    traj = record.trajectory
    robots = s.robots
    out = ['<section id="robots"><h2>Robots</h2>']
    draw = figures and traj is not None
    if draw:
        from platoon.tools.report.plots import paths_figure, robot_figure, svg_text

        out.append(
            '<figure class="wide">'
            + svg_text(paths_figure(traj, s.scenario, max_points=_FIGURE_POINTS))
            + "<figcaption>Paths in the plane: each robot's path (wide, light), its target "
            "(dark dashes, drawn on top), start ○, end ×, the formation at three instants."
            "</figcaption></figure>"
        )
    elif traj is None:
        out.append("<p>No trajectory.npz beside the summary: no figures.</p>")
    else:
        out.append(
            "<p>Figures were skipped (<code>--no-plots</code>); "
            "<code>platoon report DIR</code> draws them.</p>"
        )
    checks_by_robot: dict[str, list[Check]] = defaultdict(list)
    for c in s.checks:
        checks_by_robot[c.robot].append(c)
    limits = _limits(s)
    for rid, r in robots.items():
        out.append(f'<article class="robot" id="robot-{_e(rid)}"><h3>{_e(rid)}</h3>')
        out.append(_robot_table(rid, r, checks_by_robot.get(rid, [])))
        if draw and traj is not None and rid in traj.robots:
            fig = robot_figure(traj, rid, eta=r.eta, limits=limits, max_points=_FIGURE_POINTS)
            out.append(
                f"<figure>{svg_text(fig)}<figcaption>{_e(rid)}: ‖e‖, ‖e_p‖ and the "
                "feedback ‖K ẽ‖ (log, from a decade below the settled error), and the "
                "applied and requested (a, ω) against the plant's limits.</figcaption></figure>"
            )
        out.append("</article>")
    out.append("</section>")
    return "".join(out)


def _robot_table(rid: str, r: RobotSummary, checks: list[Check]) -> str:
    K = r.K
    sat = r.saturations
    a2 = r.assumption2
    counts = {st: sum(1 for c in checks if _shown_status(c) == st) for st in _STATUS}
    own = next((c for c in checks if c.name == "certificate"), None)
    rows = [
        ("role", _e(r.role) + (f", follows {_e(r.follows)}" if r.follows else "")),
        (
            "design",
            f"{_e(r.design.method)}; certified by the verdict: "
            + ("—" if own is None else _e(_STATUS.get(own.status, "")))
            + " (its certificate says "
            + ("certified)" if r.design.claims_certified else "not certified)"),
        ),
        ("law it is held to", _e(r.law or "its own")),
        ("K (k_p, k_v)", f"{_num(K[0][0])}, {_num(K[0][2] if len(K[0]) > 2 else None)}"),
        (
            "checks",
            f"{counts[PASSED]} passed, {counts[FAILED]} failed, "
            f"{counts[NOT_EVALUATED]} not evaluated, {counts[_TOO_LITTLE]} held on too little",
        ),
        ("hypotheses held on", _e(f"{r.hypotheses.coverage:.1%} of the run")),
        ("final ‖e_p‖ [m]", _num(r.final_position_error)),
        ("steady-state ‖e_p‖ [m]", _num(r.steady_state_position_error)),
        ("peak ‖e_p‖ [m]", _num(r.peak_position_error)),
        ("max ‖K e‖ [m/s²]", _num(r.max_feedback_norm)),
        ("α, certified [1/s]", _num(r.alpha)),
        ("η, certified [m/s²]", _num(r.eta)),
        ("steady-state bound on ‖e‖, certified [m, m/s]", _num(r.noise_bound)),
        ("saturated ticks (a, ω, v)", f"{_num(sat.accel)}, {_num(sat.omega)}, {_num(sat.speed)}"),
        (
            "held, braked ticks; max command age",
            f"{_num(r.held_ticks)}, {_num(r.braked_ticks)}; {_num(r.max_command_age_ticks)} ticks",
        ),
    ]
    if a2 is not None:
        rows.append(
            (
                "Assumption 2 (predecessor's ‖s‖ ≤ σ) [m/s²]",
                f"max {_num(a2.max_predecessor_accel)} against σ = {_num(a2.sigma)}, held on "
                + _e(f"{a2.held_fraction:.1%}"),
            )
        )
    return _table(("result", f"{_e(rid)}"), rows, "kv")


# --------------------------------------------------------------------------- timeline


@dataclass(frozen=True)
class _Row:
    """One row of the timeline: an instant (``end`` None) or a span of sim time."""

    t: float
    end: float | None
    what: str  # a key of _WHAT
    lane: str  # a robot id, or "" for the run as a whole
    label: str
    detail: str
    #: The spans a row stands for when it sums up many (else just ``[t, end]``).
    spans: tuple[tuple[float, float], ...] = ()


def _timeline_rows(record: RunRecord) -> list[_Row]:
    s = record.summary
    dt = s.dt
    rows: list[_Row] = []
    for f in s.faults.scheduled:
        kind = str(f.get("kind", ""))
        robot = str(f.get("robot", ""))
        where = f"{f['link']}/{robot}" if f.get("link") else f"{robot} ({f.get('process', '')})"
        params = ", ".join(f"{k} = {v}" for k, v in f.items() if k not in WHERE_AND_WHEN)
        rows.append(
            _Row(
                float(f.get("start", 0.0)),
                None if f.get("end") is None else float(f["end"]),
                "fault",
                robot,
                f"{kind} on {where}",
                params,
            )
        )
    for ev in record.events:
        k = ev.get("k")
        t = float(k) * dt if isinstance(k, (int, float)) else 0.0
        robot = ev.get("robot") or ""
        rows.append(
            _Row(t, None, "event", str(robot), str(ev.get("kind", "")), str(ev.get("detail", "")))
        )
    # A log's fault messages: each window as it opened and closed, the messages counted.
    acted: dict[tuple[str, str, str], list[int]] = defaultdict(list)
    for fm in record.fault_messages:
        link, action = str(fm.get("link", "")), str(fm.get("action", ""))
        robot = link.partition("/")[2]
        if action in ("window_start", "window_end"):
            rows.append(
                _Row(
                    float(fm.get("k", 0)) * dt,
                    None,
                    "channel",
                    robot,
                    f"{fm.get('fault', '')} {action.replace('_', ' ')} on {link}",
                    "",
                )
            )
        else:
            acted[(link, str(fm.get("fault", "")), action)].append(int(fm.get("k", 0)))
    for (link, fault, action), ks in acted.items():
        rows.append(
            _Row(
                min(ks) * dt,
                max(ks) * dt,
                "channel",
                link.partition("/")[2],
                f"{action} × {len(ks)} on {link} ({fault})",
                f"ticks {min(ks)}–{max(ks)}",
            )
        )
    traj = record.trajectory
    if traj is not None and traj.fallback.size:
        for i, rid in enumerate(traj.robots):
            for code, what in ((FALLBACK_HOLD, "held"), (FALLBACK_BRAKE, "braked")):
                runs = _runs(traj.fallback[:, i] == code)
                spans = [
                    (float(traj.t[a]), float(traj.t[min(b, traj.t.size - 1)])) for a, b in runs
                ]
                action = "held the last command" if code == FALLBACK_HOLD else "braked"
                if len(runs) > _MAX_SPANS_LISTED:
                    # Scattered losses (a drop fault) hold a tick here and there: one row
                    # says how many, the figure above the table shows every one.
                    n = sum(b - a for a, b in runs)
                    rows.append(
                        _Row(
                            spans[0][0],
                            spans[-1][1],
                            "policy",
                            rid,
                            f"{what} {n} ticks in {len(runs)} runs",
                            f"ticks {runs[0][0]}–{runs[-1][1] - 1}: the loss policy {action}",
                            spans=tuple(spans),
                        )
                    )
                    continue
                for (a, b), (t0, t1) in zip(runs, spans, strict=True):
                    n = b - a
                    rows.append(
                        _Row(
                            t0,
                            t1,
                            "policy",
                            rid,
                            f"{what} for {n} tick{'s' if n != 1 else ''}",
                            f"ticks {a}–{b - 1}: the loss policy {action}",
                        )
                    )
    rows.sort(key=lambda r: (r.t, r.lane, r.label))
    return rows


#: Held or braked runs of one robot listed one by one up to this many; more are one row.
_MAX_SPANS_LISTED = 5


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(
        zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True)
    )


_WHAT = {
    "fault": "scheduled fault",
    "event": "bus event",
    "channel": "fault acting (log)",
    "policy": "loss policy",
}


def _timeline_section(record: RunRecord) -> str:
    s = record.summary
    rows = _timeline_rows(record)
    mode = s.mode
    sources = ["the scenario's scheduled faults", "the held and braked ticks of trajectory.npz"]
    if record.world is not None:
        sources.append("world.json's events")
    elif mode == "log":
        sources.append("the log's events and fault messages")
    else:
        sources.append("no bus events (an in-process run has no bus)")
    out = [
        '<section id="timeline"><h2>Timeline of faults and events</h2>',
        f"<p>From {_e(', '.join(sources))}. Times are sim seconds.</p>",
    ]
    if not rows:
        out.append("<p>Nothing happened: no fault, no event, no held or braked tick.</p>")
        return "".join(out) + "</section>"
    out.append(_timeline_svg(record, rows))
    shown = rows[:MAX_TIMELINE_ROWS]
    table_rows = [
        (
            _e(f"{r.t:.2f}") + ("" if r.end is None else _e(f" – {r.end:.2f}")),
            _e(_WHAT[r.what]),
            _e(r.lane or "run"),
            _e(r.label),
            f'<span class="note">{_e(r.detail)}</span>',
        )
        for r in shown
    ]
    out.append(_table(("t [s]", "what", "robot", "", "detail"), table_rows, "timeline"))
    if len(rows) > len(shown):
        out.append(f"<p>… and {len(rows) - len(shown)} more rows, not listed.</p>")
    return "".join(out) + "</section>"


_LANE_H = 18
_LABEL_W = 90
_SVG_W = 900
_COLOURS = {
    "fault": "#c0392b",
    "channel": "#e67e22",
    "policy": "#8e44ad",
    "event": "#2c3e50",
}


def _timeline_svg(record: RunRecord, rows: list[_Row]) -> str:
    """Lanes (the run, then each robot) with spans for windows and ticks for events."""
    s = record.summary
    total = s.sim_time or max((r.end or r.t for r in rows), default=1.0)
    lanes = ["", *s.robots]
    lanes += sorted({r.lane for r in rows} - set(lanes))
    index = {lane: n for n, lane in enumerate(lanes)}
    width = _SVG_W - _LABEL_W - 10
    height = _LANE_H * len(lanes) + 24

    def x(t: float) -> float:
        return _LABEL_W + width * min(max(t / total, 0.0), 1.0) if total > 0 else _LABEL_W

    out = [
        f'<svg class="timeline" viewBox="0 0 {_SVG_W} {height}" role="img" aria-label="timeline">'
    ]
    for lane, n in index.items():
        y = n * _LANE_H
        out.append(
            f'<text x="4" y="{y + 13}" class="lane">{_e(lane or "run")}</text>'
            f'<line x1="{_LABEL_W}" y1="{y + 9}" x2="{_LABEL_W + width}" y2="{y + 9}" '
            'class="lane-axis"/>'
        )
    for r in rows:
        y = index[r.lane] * _LANE_H
        colour = _COLOURS[r.what]
        tip = f"<title>{_e(f'{r.t:.2f} s: {r.label}. {r.detail}'.strip())}</title>"
        if r.end is not None:
            for t0, t1 in r.spans or ((r.t, r.end),):
                x0, x1 = x(t0), x(t1)
                out.append(
                    f'<rect x="{x0:.1f}" y="{y + 3}" width="{max(x1 - x0, 1.5):.1f}" '
                    f'height="12" fill="{colour}" fill-opacity="0.45">{tip}</rect>'
                )
        else:
            x0 = x(r.t)
            out.append(
                f'<line x1="{x0:.1f}" y1="{y + 1}" x2="{x0:.1f}" y2="{y + 17}" '
                f'stroke="{colour}" stroke-width="2">{tip}</line>'
            )
    axis_y = len(lanes) * _LANE_H + 14
    for frac in (0.0, 0.25, 0.5, 0.75, 1.0):
        out.append(
            f'<text x="{_LABEL_W + width * frac:.1f}" y="{axis_y}" class="tick" '
            f'text-anchor="middle">{_e(f"{total * frac:.3g} s")}</text>'
        )
    out.append("</svg>")
    legend = " ".join(
        f'<span class="key" style="background:{c}"></span>{_e(_WHAT[w])}'
        for w, c in _COLOURS.items()
    )
    return "".join(out) + f'<p class="legend">{legend}; hover a mark for its detail.</p>'


# --------------------------------------------------------------------------- bus counters


def _bus_section(record: RunRecord) -> str:
    s = record.summary
    # A distributed run's bus counters and a log's source are mode-specific: Summary.extra.
    bus = s.extra.get("bus") if isinstance(s.extra.get("bus"), dict) else None
    run = s.extra.get("run_id")
    out = ['<section id="bus"><h2>Bus and loss counters</h2>']
    robots = list(s.robots)
    head = ["robot", "held ticks", "braked ticks", "max command age", "saturated (a, ω, v)"]
    if bus is not None:
        head += ["deadline misses", "stale commands", "agent: commands, rejected, stale"]
    rows = []
    for rid in robots:
        r = s.robots[rid]
        sat = r.saturations
        row = [
            _e(rid),
            _num(r.held_ticks),
            _num(r.braked_ticks),
            _num(r.max_command_age_ticks),
            f"{_num(sat.accel)}, {_num(sat.omega)}, {_num(sat.speed)}",
        ]
        if bus is not None:
            agent = (bus.get("agents") or {}).get(rid)
            row += [
                _num((bus.get("deadline_misses") or {}).get(rid, 0)),
                _num((bus.get("stale_commands") or {}).get(rid, 0)),
                "not reported (the process did not end normally)"
                if agent is None
                else f"{_num(agent.get('commands'))}, {_num(agent.get('rejected'))}, "
                f"{_num(agent.get('stale'))}",
            ]
        rows.append(row)
    out.append(_table(head, rows))
    links = s.faults.links
    if not links and record.fault_messages:
        counted: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
        for fm in record.fault_messages:
            counted[str(fm.get("link"))][str(fm.get("action"))] += 1
        links = {k: dict(v) for k, v in counted.items()}
        out.append("<h3>Fault messages in the log, per link</h3>")
    elif links:
        out.append("<h3>What the channel did, per link (messages)</h3>")
    if links:
        actions = sorted({a for c in links.values() for a in c})
        out.append(
            _table(
                ["link", *map(_e, actions)],
                [[_e(name), *(_num(c.get(a, 0)) for a in actions)] for name, c in links.items()],
            )
        )
    facts: list[tuple[str, str]] = []
    if bus is not None:
        facts.append(("bus events", _num(bus.get("events"))))
        reasons = bus.get("rejection_reasons") or {}
        facts.append(
            (
                "rejected messages",
                ", ".join(f"{_e(k)}: {_num(v)}" for k, v in reasons.items()) or "none",
            )
        )
        recorded = bus.get("recorded")
        if isinstance(recorded, dict):
            facts.append(
                (
                    "recorded",
                    f"{_num(recorded.get('messages'))} messages in "
                    f"{_e(recorded.get('file', ''))}, {_num(recorded.get('total_gaps'))} lost "
                    "(sequence gaps)",
                )
            )
    for key, label in (("clock", "clock"), ("policy", "loss policy"), ("endpoint", "endpoint")):
        if s.extra.get(key) is not None:
            facts.append((label, _e(s.extra[key])))
    world = record.world or {}
    for key, label in (("hold_s", "hold [s]"), ("deadline_s", "deadline [s]")):
        if world.get(key) is not None:
            facts.append((label, _num(world[key])))
    lock = world.get("lockstep")
    if isinstance(lock, dict):
        facts.append(
            (
                "lockstep round trip p50, p99, max [µs]",
                f"{_num(lock.get('round_trip_p50_us'))}, {_num(lock.get('round_trip_p99_us'))}, "
                f"{_num(lock.get('round_trip_max_us'))}",
            )
        )
    rt = s.extra.get("realtime")
    if isinstance(rt, dict):
        facts.append(
            (
                "realtime jitter p50, p99, max [s]",
                f"{_num(rt.get('jitter_p50_s'))}, {_num(rt.get('jitter_p99_s'))}, "
                f"{_num(rt.get('jitter_max_s'))}",
            )
        )
    if s.mode == "log":
        facts.append(
            ("ticks in the log", f"{_num(s.extra.get('recorded_ticks'))} of {_num(s.ticks)}")
        )
        facts.append(("salvaged file", _num(s.extra.get("salvaged"))))
    codes = s.extra.get("exit_codes")
    if isinstance(codes, dict):
        facts.append(("exit codes", ", ".join(f"{_e(k)}: {_num(v)}" for k, v in codes.items())))
    if facts:
        out.append(_table(("counter", "value"), facts, "kv"))
    if bus is not None:
        keys = sorted(set(bus.get("published", {})) | set(bus.get("received", {})))
        if keys:
            out.append("<details><summary>Messages per bus key</summary>")
            out.append(
                _table(
                    ("key", "published", "received", "rejected"),
                    [
                        (
                            _e(_short_key(k, run)),
                            _num(bus.get("published", {}).get(k, 0)),
                            _num(bus.get("received", {}).get(k, 0)),
                            _num((bus.get("rejected") or {}).get(k, 0)),
                        )
                        for k in keys
                    ],
                )
            )
            out.append("</details>")
    return "".join(out) + "</section>"


# --------------------------------------------------------------------------- the command


def _command_section(record: RunRecord) -> str:
    s = record.summary
    command = s.command
    out = ['<section id="reproduce"><h2>Run it again</h2>']
    if command:
        out.append(
            f'<pre><code id="command">{_e(command)}</code></pre>'
            '<button type="button" id="copy" hidden>copy</button>'
        )
        notes = []
        if s.mode == "log":
            notes.append("runs the log's scenario and seed again, lockstep, and compares the logs")
        else:
            notes.append(
                "from the directory the run was started in (the scenario's path is as given "
                "then); the seed is the one the run used"
            )
            notes.append(
                "not recorded, so not repeated: --hold, --deadline, an in-process --policy, "
                "--agent-command and --secure"
            )
        if any(ev.get("kind") in ("live_fault", "live_fault_rejected") for ev in record.events):
            notes.append("live faults were applied during the run (platoon fault): it does not")
        world = record.world or {}
        if world.get("hold_s") is not None:
            notes.append(
                f"this run's --hold was {world['hold_s']} s and --deadline "
                f"{world.get('deadline_s')} s (world.json)"
            )
        out.append("<ul>" + "".join(f"<li>{_e(n)}</li>" for n in notes) + "</ul>")
    else:
        out.append(
            "<p>The summary records no command: its scenario was not read from a file, or "
            "it was written by a version without <code>command</code>. "
            f"Scenario file: <code>{_e(s.scenario_file)}</code>, seed "
            f"{_num(s.seed)}.</p>"
        )
    return "".join(out) + "</section>"


def _footer(record: RunRecord) -> str:
    from platoon.protocol.constants import DISTRIBUTION

    try:
        ver = version(DISTRIBUTION)
    except PackageNotFoundError:  # a tree that is not installed: the footer says so
        ver = "(not installed)"
    return (
        f"<footer>Written by {_e(DISTRIBUTION)} {_e(ver)} from {_e(record.source)}. "
        "Self-contained: no network is used to view it.</footer>"
    )


_CSS = """
:root{--fg:#1d2330;--muted:#5b6472;--line:#d9dde3;--pass:#1e7d3a;--fail:#b3261e;--nv:#9a6700}
*{box-sizing:border-box}
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,"DejaVu Sans",sans-serif;
color:var(--fg);margin:0 auto;max-width:1100px;padding:1.2rem 1.5rem 3rem;background:#fff}
h1{margin:.2rem 0;font-size:2.4rem;letter-spacing:.04em}
h2{margin-top:2.2rem;border-bottom:1px solid var(--line);padding-bottom:.2rem}
h3{margin:1.4rem 0 .4rem}
.verdict{border-left:.5rem solid var(--muted);padding:.6rem 1rem;background:#f6f7f9}
.v-passed{border-color:var(--pass)}.v-passed h1{color:var(--pass)}
.v-failed{border-color:var(--fail)}.v-failed h1{color:var(--fail)}
.v-not-verified{border-color:var(--nv)}.v-not-verified h1{color:var(--nv)}
.meta{color:var(--muted);margin:.1rem 0 .6rem}
.head{font-weight:600}
.reasons{margin:.2rem 0;padding-left:1.2rem}
.reasons li{margin:.15rem 0}
table{border-collapse:collapse;margin:.5rem 0;font-size:.9rem;width:100%}
th,td{border-bottom:1px solid var(--line);padding:.25rem .5rem;text-align:left;vertical-align:top}
th{background:#f0f2f5}
table.kv{width:auto;min-width:50%}
table.kv td:first-child{color:var(--muted);white-space:nowrap}
.note{color:var(--muted);font-size:.82rem}
.st{font-weight:600;white-space:nowrap}
.st-passed{color:var(--pass)}.st-failed{color:var(--fail)}.st-not-evaluated{color:var(--nv)}
.st-held-on-too-little{color:var(--nv)}.st-not-applicable{color:var(--muted)}
figure{margin:.6rem 0}
figure svg{max-width:100%;height:auto;display:block}
figcaption{color:var(--muted);font-size:.85rem}
svg.timeline{width:100%;height:auto;border:1px solid var(--line);background:#fcfcfd}
svg.timeline .lane{font-size:11px;fill:var(--fg)}
svg.timeline .tick{font-size:10px;fill:var(--muted)}
svg.timeline .lane-axis{stroke:var(--line)}
.legend{font-size:.85rem;color:var(--muted)}
.key{display:inline-block;width:.8rem;height:.8rem;margin:0 .25rem 0 .8rem;opacity:.6}
pre{background:#f0f2f5;padding:.6rem .8rem;overflow-x:auto;border-radius:4px}
footer{margin-top:3rem;color:var(--muted);font-size:.8rem}
"""

#: The page's one script: a button that copies the command (shown only where the browser
#: offers the clipboard; a refusal is said on the button, never thrown).
_SCRIPT = """
(function(){
  var b=document.getElementById('copy'),c=document.getElementById('command');
  if(!b||!c||!navigator.clipboard){return;}
  b.hidden=false;
  b.addEventListener('click',function(){
    navigator.clipboard.writeText(c.textContent).then(
      function(){b.textContent='copied';},function(){b.textContent='copy refused';});
  });
})();
"""
