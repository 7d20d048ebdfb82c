"""Planted bugs: each is a one-place edit of the real source, applied in a fresh process.

``python tests/mutants.py NAME`` applies mutant ``NAME`` to its module, runs its scenario
in-process and prints the verdict as one JSON object; ``test_mutants.py`` runs them all.
The edit is textual, so a mutant whose text no longer occurs in the source fails loudly
instead of silently testing nothing.
"""

from __future__ import annotations

import importlib
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Mutant:
    """A planted bug: replace ``old`` by ``new`` (exactly once) in ``module``."""

    name: str
    bug: str
    module: str
    old: str
    new: str
    scenario: str
    noise_free: bool = False
    #: False for a bug the verdict is known not to catch (docs/outputs.md says why).
    caught: bool = True


MUTANTS: tuple[Mutant, ...] = (
    Mutant(
        "robust-term-sign",
        "the follower's robust term pushes along BᵀPẽ instead of against it",
        "platoon.agents.control",
        "            u1 -= scale * w1\n            u2 -= scale * w2",
        "            u1 += scale * w1\n            u2 += scale * w2",
        "paper-5.1-formation-case1-printed",
    ),
    Mutant(
        "halved-gain",
        "the leader's law applies K/2 while it publishes K",
        "platoon.agents.control",
        '        self.K = _gain_rows(K, "K")\n        self.reference = reference',
        '        self.K = tuple(tuple(0.5 * x for x in r) for r in _gain_rows(K, "K"))\n'
        "        self.reference = reference",
        "paper-4.1-single-designed",
    ),
    Mutant(
        "omega-map-sign",
        "the (a, ω) map's ω has the wrong sign",
        "platoon.agents.control",
        "    return c * u1 + s * u2, (-s * u1 + c * u2) / effective_speed(v, v_min)",
        "    return c * u1 + s * u2, (s * u1 - c * u2) / effective_speed(v, v_min)",
        "paper-5.2-formation-case2-printed",
    ),
    Mutant(
        "stale-measurement",
        "the leader answers tick k with tick k−1's measurement (stamped k)",
        "platoon.agents.control",
        '        """The command answering ``meas``."""\n'
        "        (px, py), (vx, vy), (ax, ay) = self.reference.sample(meas.k * self.dt)",
        '        """The command answering ``meas``."""\n'
        "        import msgspec\n"
        "        prev = getattr(self, '_prev', meas)\n"
        "        self._prev = meas\n"
        "        meas = msgspec.structs.replace(prev, k=meas.k)\n"
        "        (px, py), (vx, vy), (ax, ay) = self.reference.sample(meas.k * self.dt)",
        "paper-5.2-formation-case2-printed",
        noise_free=True,
    ),
    Mutant(
        "wrong-predecessor",
        "the world measures every follower relative to the leader, not its predecessor",
        "platoon.world.sensors",
        "            j = self._pred[i]\n",
        "            j = None if self._pred[i] is None else 0\n",
        "paper-5.2-formation-case2-printed",
    ),
    Mutant(
        "reference-time",
        "the leader evaluates its reference one tick late",
        "platoon.agents.control",
        "        (px, py), (vx, vy), (ax, ay) = self.reference.sample(meas.k * self.dt)",
        "        (px, py), (vx, vy), (ax, ay) = self.reference.sample((meas.k - 1) * self.dt)",
        "paper-5.2-formation-case2-printed",
        noise_free=True,
    ),
    Mutant(
        "no-v-floor",
        "the (a, ω) map's v_eff floor is removed (only v = 0 is guarded)",
        "platoon.agents.control",
        "    mag = max(abs(v), v_min)",
        "    mag = abs(v) if v != 0.0 else v_min",
        "paper-5.2-formation-case2-printed",
        caught=False,
    ),
    Mutant(
        "velocity-noise-scale",
        "the world adds ten times the declared velocity noise",
        "platoon.world.sensors",
        "                    vel=(float(vx + nvx), float(vy + nvy)),",
        "                    vel=(float(vx + 10.0 * nvx), float(vy + 10.0 * nvy)),",
        "paper-4.1-single-designed",
    ),
    Mutant(
        "boundary-layer-width",
        "the follower's boundary layer is ten times wider than the ρ it publishes",
        "platoon.agents.control",
        "        self.rho = float(rho)\n        self.offset = offset",
        "        self.rho = 10.0 * float(rho)\n        self.offset = offset",
        "chain-10-lemniscate",
        caught=False,
    ),
    Mutant(
        "hypothesis-ignores-saturation",
        "the verdict's hypothesis check ignores input saturation (and so the low-speed map)",
        "platoon.tools.verdict.hypotheses",
        '        "v_min": ~(np.abs(v_now) < robot.v_min),\n'
        '        "no_saturation": ~np.any(traj.cmd[:, i, :] != traj.requested[:, i, :], axis=1),',
        '        "v_min": np.ones(traj.ticks, dtype=bool),\n'
        '        "no_saturation": np.ones(traj.ticks, dtype=bool),',
        "paper-5.2-formation-case2-printed",
        caught=False,
    ),
    Mutant(
        "gain-sign-convention",
        "the leader's law applies u = −K e (python-control's convention) instead of u = +K e",
        "platoon.agents.control",
        "        f1, f2 = _matvec(self.K, e)\n        u1 = f1 + ax",
        "        f1, f2 = _matvec(self.K, e)\n        f1, f2 = -f1, -f2\n        u1 = f1 + ax",
        "paper-4.1-single-designed",
    ),
    Mutant(
        "offset-sign",
        "the follower regulates p − p_pred + d instead of p − p_pred − d",
        "platoon.agents.control",
        "        e = (meas.pos[0] - dx, meas.pos[1] - dy, meas.vel[0] - ddx, meas.vel[1] - ddy)\n"
        "        f1, f2 = _matvec(self.K, e)\n        u1 = f1 + dddx",
        "        e = (meas.pos[0] + dx, meas.pos[1] + dy, meas.vel[0] - ddx, meas.vel[1] - ddy)\n"
        "        f1, f2 = _matvec(self.K, e)\n        u1 = f1 + dddx",
        "paper-5.2-formation-case2-printed",
    ),
    Mutant(
        "publishes-R-for-P",
        "the design returns R instead of P = R⁻¹ (the law and the certificate both use it)",
        "platoon.agents.lmi",
        "    P = _sym(np.linalg.inv(best.R))",
        "    P = _sym(best.R)",
        "paper-4.1-single-designed",
    ),
    Mutant(
        "plant-velocity-stage",
        "the plant's RK4 sum for v drops a stage (v̇ = 2a/3)",
        "platoon.world.plant",
        "            v_new = v + sixth * (a_sat + 2.0 * a_sat + 2.0 * a_sat + a_sat)",
        "            v_new = v + sixth * (a_sat + 2.0 * a_sat + a_sat)",
        "paper-4.1-single-designed",
    ),
    Mutant(
        "follower-velocity-error-sign",
        "the follower's velocity error is taken predecessor minus self",
        "platoon.agents.control",
        "        e = (meas.pos[0] - dx, meas.pos[1] - dy, meas.vel[0] - ddx, meas.vel[1] - ddy)\n"
        "        f1, f2 = _matvec(self.K, e)\n        u1 = f1 + dddx",
        "        e = (meas.pos[0] - dx, meas.pos[1] - dy, ddx - meas.vel[0], ddy - meas.vel[1])\n"
        "        f1, f2 = _matvec(self.K, e)\n        u1 = f1 + dddx",
        "paper-5.2-formation-case2-printed",
    ),
)


def apply(m: Mutant) -> None:
    """Re-execute ``m.module`` with the edit and rebind what other modules imported from it."""
    mod = importlib.import_module(m.module)
    path = Path(mod.__file__ or "")
    src = path.read_text()
    if src.count(m.old) != 1:
        raise SystemExit(f"mutant {m.name}: its text occurs {src.count(m.old)} times in {path}")
    ns = dict(mod.__dict__)
    exec(compile(src.replace(m.old, m.new), str(path), "exec"), ns)
    for name, new in ns.items():
        old = mod.__dict__.get(name)
        if old is new or not (callable(new) and getattr(new, "__module__", None) == m.module):
            continue
        for other in list(sys.modules.values()):
            if getattr(other, "__name__", "").startswith("platoon") and (
                getattr(other, name, None) is old
            ):
                setattr(other, name, new)


def main(name: str) -> None:
    from platoon.tools.inprocess import run_in_process
    from platoon.tools.runner import summarise_in_process

    sys.path.insert(0, str(Path(__file__).parent))
    from helpers import scenario

    (m,) = [m for m in MUTANTS if m.name == name] if name != "none" else [None]  # type: ignore[list-item]
    scn_name = sys.argv[2] if len(sys.argv) > 2 else (m.scenario if m else "")
    noise_free = (m is not None and m.noise_free) or "--noise-free" in sys.argv
    # Import everything the run uses first, so that the rebinding reaches every importer.
    import platoon.agents.build
    import platoon.tools.report.summary
    import platoon.world.world  # noqa: F401

    if m is not None:
        apply(m)
    scn = scenario(scn_name)
    if noise_free:
        scn = scn.with_overrides(noise_free=True)
    summary = summarise_in_process(run_in_process(scn))
    first, first_at = None, math.inf
    for c in summary["checks"]:
        at = 0.0 if c["at"] is None else c["at"]  # a claim about the design fails at once
        if c["status"] == "failed" and at < first_at:
            first, first_at = c, at
    print(
        json.dumps(
            {
                "verdict": summary["verdict"],
                "failed": summary["failed_checks"],
                "first": None
                if first is None
                else {"check": f"{first['name']}:{first['robot']}", "at": first_at},
                "dt": summary["dt"],
            }
        )
    )


if __name__ == "__main__":
    main(sys.argv[1])
