"""Planted bugs: each is an edit of the real source, applied in a fresh process.

``python tests/mutants.py NAME`` applies mutant ``NAME``, runs its shipped scenario as
shipped (with its noise) and prints the verdict as one JSON object; ``test_mutants.py``
runs them all and checks docs/outputs.md's table against what they showed.

A mutant of the laws, the world or the certificates is run in-process (the reference, bit
for bit the lockstep distributed run). A mutant of the agent process (``agent`` set) is run
distributed: ``platoon run`` starts that robot's agent through ``--agent-command`` as
``python tests/mutants.py --agent NAME -- agent ARGS``, which applies the edit in the agent
process and runs ``platoon agent``; the verdict is the run's own. The edits are textual, so
a mutant whose text no longer occurs in the source fails loudly instead of silently
testing nothing.
"""

from __future__ import annotations

import importlib
import json
import math
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Edit:
    """Replace ``old`` by ``new`` (exactly once) in ``module``."""

    module: str
    old: str
    new: str


@dataclass(frozen=True)
class Mutant:
    """A planted bug: its edits, the kind of bug, and the shipped scenario it is run on."""

    name: str
    kind: str
    bug: str
    edits: tuple[Edit, ...]
    scenario: str
    #: The robot whose agent process runs the edited code (a distributed run), or None.
    agent: str | None = None
    #: False for a bug the verdict is known not to catch (docs/outputs.md says why).
    caught: bool = True


CONTROL = "platoon.agents.control"
BUILTIN = "platoon.agents.builtin"
PROCESS = "platoon.agents.process"
CASE2 = "paper-5.2-formation-case2-printed"
CHAIN4 = "chain-4-string-stable"

_LEADER_E = (
    "        e = (meas.pos[0] - px, meas.pos[1] - py, meas.vel[0] - vx, meas.vel[1] - vy)\n"
    "        f1, f2 = _matvec(self.K, e)\n        u1 = f1 + ax"
)
_FOLLOWER_E = (
    "        e = (meas.pos[0] - dx, meas.pos[1] - dy, meas.vel[0] - ddx, meas.vel[1] - ddy)\n"
    "        f1, f2 = _matvec(self.K, e)\n        u1 = f1 + dddx"
)
_FOLLOWER_OFFSET = (
    "        (dx, dy), (ddx, ddy), (dddx, dddy) = self.offset.sample(meas.k * self.dt)\n"
)
_LEADER_GAIN = '        self.K = _gain_rows(K, "K")\n        self.reference = reference'
_HALF_GAIN = (
    '        self.K = tuple(tuple(0.5 * x for x in r) for r in _gain_rows(K, "K"))\n'
    "        self.reference = reference"
)
_DESIGNED = (
    '            raise type(exc)(f"robot {robot.id}: {exc}") from exc\n'
    "        if robot.is_leader:\n"
)


def _lie(field: str, factor: float, leader_only: bool = False) -> Edit:
    """The published certificate's ``field`` multiplied by ``factor`` (the law untouched)."""
    change = (
        f"design = replace(design, certificate=replace(design.certificate, "
        f"{field}=design.certificate.{field} * {factor!r}))\n"
    )
    if leader_only:
        new = _DESIGNED + "            " + change
    else:
        new = _DESIGNED.replace(
            "        if robot.is_leader:\n", "        " + change + "        if robot.is_leader:\n"
        )
    return Edit(BUILTIN, _DESIGNED, new)


MUTANTS: tuple[Mutant, ...] = (
    # ----------------------------------------------------------------- the laws
    Mutant(
        "robust-term-sign",
        "law",
        "the follower's robust term pushes along BᵀPẽ instead of against it",
        (
            Edit(
                CONTROL,
                "            u1 -= scale * w1\n            u2 -= scale * w2",
                "            u1 += scale * w1\n            u2 += scale * w2",
            ),
        ),
        "paper-5.1-formation-case1-printed",
    ),
    Mutant(
        "halved-gain",
        "law",
        "the leader's law applies K/2 while it publishes K and its true certificate",
        (Edit(CONTROL, _LEADER_GAIN, _HALF_GAIN),),
        CASE2,
    ),
    Mutant(
        "leader-x-sign",
        "law",
        "the leader's x feedback has the wrong sign (x_r − x instead of x − x_r)",
        (Edit(CONTROL, _LEADER_E, _LEADER_E.replace("meas.pos[0] - px", "px - meas.pos[0]")),),
        CASE2,
    ),
    Mutant(
        "follower-y-sign",
        "law",
        "the follower reads its relative y position and velocity with the wrong sign",
        (
            Edit(
                CONTROL,
                _FOLLOWER_E,
                _FOLLOWER_E.replace("meas.pos[1] - dy", "-meas.pos[1] - dy").replace(
                    "meas.vel[1] - ddy", "-meas.vel[1] - ddy"
                ),
            ),
        ),
        CASE2,
    ),
    Mutant(
        "omega-map-sign",
        "law",
        "the (a, ω) map's ω has the wrong sign",
        (
            Edit(
                CONTROL,
                "    return c * u1 + s * u2, (-s * u1 + c * u2) / effective_speed(v, v_min)",
                "    return c * u1 + s * u2, (s * u1 - c * u2) / effective_speed(v, v_min)",
            ),
        ),
        CASE2,
    ),
    Mutant(
        "gain-sign-convention",
        "law",
        "the leader's law applies u = −K e (python-control's convention) instead of u = +K e",
        (
            Edit(
                CONTROL,
                "        f1, f2 = _matvec(self.K, e)\n        u1 = f1 + ax",
                "        f1, f2 = _matvec(self.K, e)\n        f1, f2 = -f1, -f2\n        u1 = f1 + ax",
            ),
        ),
        "paper-4.1-single-designed",
    ),
    Mutant(
        "stale-measurement",
        "law",
        "the leader answers tick k with tick k−1's measurement (stamped k)",
        (
            Edit(
                CONTROL,
                '        """The command answering ``meas``."""\n'
                "        (px, py), (vx, vy), (ax, ay) = self.reference.sample(meas.k * self.dt)",
                '        """The command answering ``meas``."""\n'
                "        import msgspec\n"
                "        prev = getattr(self, '_prev', meas)\n"
                "        self._prev = meas\n"
                "        meas = msgspec.structs.replace(prev, k=meas.k)\n"
                "        (px, py), (vx, vy), (ax, ay) = self.reference.sample(meas.k * self.dt)",
            ),
        ),
        CASE2,
    ),
    Mutant(
        "reference-time",
        "law",
        "the leader evaluates its reference one tick late",
        (
            Edit(
                CONTROL,
                "        (px, py), (vx, vy), (ax, ay) = self.reference.sample(meas.k * self.dt)",
                "        (px, py), (vx, vy), (ax, ay) = self.reference.sample((meas.k - 1) * self.dt)",
            ),
        ),
        CASE2,
    ),
    Mutant(
        "no-feedforward",
        "law",
        "the leader leaves out the reference's acceleration a_r",
        (
            Edit(
                CONTROL,
                "        u1 = f1 + ax\n        u2 = f2 + ay",
                "        u1 = f1\n        u2 = f2",
            ),
        ),
        "paper-4.1-single-printed",
    ),
    Mutant(
        "offset-sign",
        "law",
        "the follower regulates p − p_pred + d instead of p − p_pred − d",
        (
            Edit(
                CONTROL,
                _FOLLOWER_E,
                _FOLLOWER_E.replace(
                    "meas.pos[0] - dx, meas.pos[1] - dy", "meas.pos[0] + dx, meas.pos[1] + dy"
                ),
            ),
        ),
        CASE2,
    ),
    Mutant(
        "offset-2-percent",
        "law",
        "the follower's formation offset is 2 % too large",
        (
            Edit(
                CONTROL,
                _FOLLOWER_E,
                _FOLLOWER_E.replace(
                    "meas.pos[0] - dx, meas.pos[1] - dy",
                    "meas.pos[0] - 1.02 * dx, meas.pos[1] - 1.02 * dy",
                ),
            ),
        ),
        CASE2,
    ),
    Mutant(
        "offset-late",
        "law",
        "the follower samples its (moving) offset 5 ticks late",
        (
            Edit(
                CONTROL,
                _FOLLOWER_OFFSET,
                _FOLLOWER_OFFSET.replace("meas.k * self.dt", "(meas.k - 5) * self.dt"),
            ),
        ),
        CASE2,
    ),
    Mutant(
        "follower-velocity-error-sign",
        "law",
        "the follower's velocity error is taken predecessor minus self",
        (
            Edit(
                CONTROL,
                _FOLLOWER_E,
                _FOLLOWER_E.replace(
                    "meas.vel[0] - ddx, meas.vel[1] - ddy", "ddx - meas.vel[0], ddy - meas.vel[1]"
                ),
            ),
        ),
        CASE2,
    ),
    Mutant(
        "robust-term-rows",
        "law",
        "the follower's robust term uses P's position rows instead of BᵀP",
        (
            Edit(
                CONTROL,
                '        self.BtP = _gain_rows(P_arr[2:4, :], "B^T P")',
                '        self.BtP = _gain_rows(P_arr[0:2, :], "B^T P")',
            ),
        ),
        CASE2,
    ),
    Mutant(
        "boundary-layer-width",
        "law",
        "the follower's boundary layer is ten times wider than the ρ of its scenario",
        (
            Edit(
                CONTROL,
                "        self.rho = float(rho)\n        self.offset = offset",
                "        self.rho = 10.0 * float(rho)\n        self.offset = offset",
            ),
        ),
        "chain-10-lemniscate",
    ),
    Mutant(
        "no-v-floor",
        "law",
        "the (a, ω) map's v_eff floor is removed (only v = 0 is guarded)",
        (Edit(CONTROL, "    mag = max(abs(v), v_min)", "    mag = abs(v) if v != 0.0 else v_min"),),
        CASE2,
    ),
    # ------------------------------------------------------- the string-stable law
    Mutant(
        "stale-feedforward",
        "law",
        "the string-stable follower feeds forward its predecessor's previous command",
        (
            Edit(
                BUILTIN,
                "        law.lead = cmd.u  # type: ignore[union-attr]\n",
                "        law.lead = getattr(self, '_prev', (0.0, 0.0))  # type: ignore[union-attr]\n"
                "        self._prev = cmd.u\n",
            ),
        ),
        CHAIN4,
    ),
    Mutant(
        "doubled-feedforward",
        "law",
        "the string-stable follower adds its predecessor's command twice",
        (
            Edit(
                CONTROL,
                "            u1 += self.lead[0]\n            u2 += self.lead[1]",
                "            u1 += 2.0 * self.lead[0]\n            u2 += 2.0 * self.lead[1]",
            ),
        ),
        CHAIN4,
    ),
    Mutant(
        "missing-feedforward",
        "law",
        "the string-stable controller declares its law but feeds nothing forward",
        (Edit(BUILTIN, "    lead_feedforward = True\n", "    lead_feedforward = False\n"),),
        CHAIN4,
    ),
    # ------------------------------------------------------------------ the agent
    Mutant(
        "agent-wrong-predecessor",
        "agent",
        "f2's agent takes the leader for its predecessor (vehicle-to-vehicle)",
        (
            Edit(
                PROCESS,
                "        self.follows = controller.follows\n",
                '        self.follows = "leader" if controller.follows else None\n',
            ),
        ),
        CHAIN4,
        agent="f2",
    ),
    Mutant(
        "agent-answers-twice",
        "agent",
        "f1's agent publishes every command twice",
        (
            Edit(
                PROCESS,
                "                    self.cmd_pub.put(encode(CmdMsg(run=self.run, seq=self.seq_cmd, cmd=cmd)))\n"
                "                    self.seq_cmd += 1\n",
                "                    self.cmd_pub.put(encode(CmdMsg(run=self.run, seq=self.seq_cmd, cmd=cmd)))\n"
                "                    self.seq_cmd += 1\n"
                "                    self.cmd_pub.put(encode(CmdMsg(run=self.run, seq=self.seq_cmd, cmd=cmd)))\n"
                "                    self.seq_cmd += 1\n",
            ),
        ),
        CHAIN4,
        agent="f1",
    ),
    # ------------------------------------------------------- the plant and the world
    Mutant(
        "wrong-predecessor",
        "world",
        "the world measures every follower relative to the leader, not its predecessor",
        (
            Edit(
                "platoon.world.sensors",
                "            j = self._pred[i]\n",
                "            j = None if self._pred[i] is None else 0\n",
            ),
        ),
        CASE2,
    ),
    Mutant(
        "velocity-noise-scale",
        "world",
        "the world adds ten times the declared velocity noise",
        (
            Edit(
                "platoon.world.sensors",
                "                    vel=(float(vx + nvx), float(vy + nvy)),",
                "                    vel=(float(vx + 10.0 * nvx), float(vy + 10.0 * nvy)),",
            ),
        ),
        "paper-4.1-single-designed",
    ),
    Mutant(
        "heading-bias",
        "world",
        "the world's odometry reports the heading 1 mrad off",
        (
            Edit(
                "platoon.world.sensors",
                "                    theta=float(theta + nth),",
                "                    theta=float(theta + nth + 1e-3),",
            ),
        ),
        CASE2,
    ),
    Mutant(
        "plant-velocity-stage",
        "world",
        "the plant's RK4 sum for v drops a stage (v̇ = 2a/3)",
        (
            Edit(
                "platoon.world.plant",
                "            v_new = v + sixth * (a_sat + 2.0 * a_sat + 2.0 * a_sat + a_sat)",
                "            v_new = v + sixth * (a_sat + 2.0 * a_sat + a_sat)",
            ),
        ),
        "paper-4.1-single-designed",
    ),
    Mutant(
        "plant-y-cos",
        "world",
        "the plant's second RK4 stage for y uses cos θ instead of sin θ",
        (
            Edit(
                "platoon.world.plant",
                "            k2y = v2 * math.sin(th2)",
                "            k2y = v2 * math.cos(th2)",
            ),
        ),
        CASE2,
    ),
    Mutant(
        "omega-unclipped",
        "world",
        "the plant applies the requested ω without clipping it to its limit",
        (
            Edit(
                "platoon.world.plant",
                "            w_sat = min(max(wi, -wmax), wmax)",
                "            w_sat = wi",
            ),
        ),
        CASE2,
    ),
    # ---------------------------------------------------------- lying certificates
    Mutant(
        "lie-b",
        "certificate",
        "every certificate publishes b ×100 (the law is right)",
        (_lie("b", 100.0),),
        CASE2,
    ),
    Mutant(
        "lie-noise-bound",
        "certificate",
        "the leader's certificate publishes its noise bound ×10 (the law is right)",
        (_lie("noise_bound", 10.0, leader_only=True),),
        CASE2,
    ),
    Mutant(
        "lie-alpha",
        "certificate",
        "every certificate publishes alpha ×10 (the law is right)",
        (_lie("alpha", 10.0),),
        CASE2,
    ),
    Mutant(
        "halved-gain-lying-certificate",
        "certificate",
        "the leader applies K/2 and publishes b ×100 and its noise bound ×10",
        (
            Edit(CONTROL, _LEADER_GAIN, _HALF_GAIN),
            Edit(
                BUILTIN,
                _DESIGNED,
                _DESIGNED
                + (
                    "            design = replace(design, certificate=replace(design.certificate, "
                    "b=design.certificate.b * 100.0, noise_bound=design.certificate.noise_bound * 10.0))\n"
                ),
            ),
        ),
        CASE2,
    ),
    Mutant(
        "publishes-R-for-P",
        "certificate",
        "the design returns R instead of P = R⁻¹ (the law and the certificate both use it)",
        (
            Edit(
                "platoon.agents.lmi", "    P = _sym(np.linalg.inv(best.R))", "    P = _sym(best.R)"
            ),
        ),
        "paper-4.1-single-designed",
    ),
    # --------------------------------------------------------------- the verifier
    Mutant(
        "hypothesis-ignores-saturation",
        "verifier",
        "the verdict's hypothesis check ignores input saturation (and so the low-speed map)",
        (
            Edit(
                "platoon.tools.verdict.hypotheses",
                '        "v_min": ~(np.abs(v_now) < robot.v_min),\n'
                '        "no_saturation": ~np.any(traj.cmd[:, i, :] != traj.requested[:, i, :], axis=1),',
                '        "v_min": np.ones(traj.ticks, dtype=bool),\n'
                '        "no_saturation": np.ones(traj.ticks, dtype=bool),',
            ),
        ),
        CASE2,
        caught=False,
    ),
)


def apply(m: Mutant) -> None:
    """Re-execute each edited module and rebind what other modules imported from it."""
    for edit in m.edits:
        mod = importlib.import_module(edit.module)
        path = Path(mod.__file__ or "")
        src = path.read_text()
        if src.count(edit.old) != 1:
            raise SystemExit(
                f"mutant {m.name}: its text occurs {src.count(edit.old)} times in {path}"
            )
        ns = dict(mod.__dict__)
        exec(compile(src.replace(edit.old, edit.new), str(path), "exec"), ns)
        for name, new in ns.items():
            old = mod.__dict__.get(name)
            if old is new or not (
                callable(new) and getattr(new, "__module__", None) == edit.module
            ):
                continue
            for other in list(sys.modules.values()):
                if getattr(other, "__name__", "").startswith("platoon") and (
                    getattr(other, name, None) is old
                ):
                    setattr(other, name, new)


def _first_failure(summary: dict[str, object]) -> dict[str, object] | None:
    first, first_at = None, math.inf
    for c in summary["checks"]:  # type: ignore[attr-defined]
        at = 0.0 if c["at"] is None else c["at"]  # a claim about the design fails at once
        if c["status"] == "failed" and at < first_at:
            first, first_at = c, at
    if first is None:
        return None
    return {"check": f"{first['name']}:{first['robot']}", "at": first_at}


def _in_process(m: Mutant | None, scn_name: str) -> dict[str, object]:
    from platoon.tools.inprocess import run_in_process
    from platoon.tools.runner import summarise_in_process

    sys.path.insert(0, str(Path(__file__).parent))
    from helpers import scenario

    # Import everything the run uses first, so that the rebinding reaches every importer.
    import platoon.agents.build
    import platoon.tools.verdict.summary
    import platoon.world.world  # noqa: F401

    if m is not None:
        apply(m)
    return summarise_in_process(run_in_process(scenario(scn_name))).to_dict()


def _distributed(m: Mutant) -> dict[str, object]:
    exe = Path(sys.executable).with_name("platoon")
    me = f"{sys.executable} {Path(__file__).resolve()} --agent {m.name} --"
    command = (
        f"{m.agent}={me} agent --robot {{robot}} --run {{run}} --connect {{connect}} {{scenario}}"
    )
    with tempfile.TemporaryDirectory() as out:
        res = subprocess.run(
            [
                str(exe),
                "run",
                str(ROOT / "scenarios" / f"{m.scenario}.toml"),
                "-o",
                out,
                "-q",
                "--no-plots",
                "--allow-failed-checks",
                "--agent-command",
                command,
            ],
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
        if res.returncode != 0:
            raise SystemExit(
                f"mutant {m.name}: platoon run exited {res.returncode}: {res.stderr[-2000:]}"
            )
        return json.loads((Path(out) / "summary.json").read_text())


def main(argv: list[str]) -> None:
    if argv[:1] == ["--agent"]:  # inside a launched agent: apply, then be `platoon agent`
        name, rest = argv[1], argv[argv.index("--") + 1 :]
        (m,) = [m for m in MUTANTS if m.name == name]
        apply(m)
        from platoon.tools.cli import main as cli_main

        sys.argv = ["platoon", *rest]
        cli_main()
        return
    name = argv[0]
    m = None if name == "none" else next(x for x in MUTANTS if x.name == name)
    scn_name = argv[1] if len(argv) > 1 else (m.scenario if m else CASE2)
    summary = _distributed(m) if m is not None and m.agent else _in_process(m, scn_name)
    print(
        json.dumps(
            {
                "verdict": summary["verdict"],
                "failed": summary["failed_checks"],
                "first": _first_failure(summary),
                "dt": summary["dt"],
            }
        )
    )


if __name__ == "__main__":
    main(sys.argv[1:])
