"""One check per guarantee that a robot's design claims, evaluated on every window.

A check is evaluated on the windows where the theorem's hypotheses hold
(:mod:`platoon.tools.verdict.hypotheses`), each from the state at its start, and
enforces the limit it reports. Its ``status`` is ``"passed"`` (evaluated, held),
``"failed"`` (evaluated, violated at ``at``) or ``"not evaluated"`` (``note`` says why);
``coverage`` is the fraction of the run's steps it was evaluated on.

==================  =================================================  ====================
check               claim (theory.md, docs/theory-notes.md §12)         value ≤ limit
==================  =================================================  ====================
``gain_certified``  a scenario's pinned gain passes its LMIs            —
``certificate``     the published ``α``, ``b``, ``η``, ``K`` and ``P``  —
                    can be what they claim (only reported when not)
``lyapunov``        ``V(t)`` within the comparison bound from one step  max ``V/bound``, 1
                    back and from the window's start (Theorem 1/4,
                    Lemma 1, robust term, ``φ``, sampled data)
``decay``           ``‖e(t)‖ ≤`` the norm envelope, ``√κ`` form (looser  max ``‖e‖/env``, 1
                    than ``lyapunov``: it fails only if that fails)
``noise_bound``     once ``√V`` enters its invariant level set it       max ``‖e‖``, the
                    stays: ``‖e(t)‖ ≤ R/√λmin``                         carried radius
``feedback_bound``  ``‖K e(t)‖ < η`` while ``E = {V ≤ 1}`` is           max ``‖Ke‖``, ``η``
                    invariant (Theorem 2/5)
``input_bound``     ``‖u‖ ≤ η + σ + ‖K‖√Δe`` on the same steps           max ``‖u‖``, limit
                    (Theorem 5; the leader's ``u − a_r``)
==================  =================================================  ====================

The comparisons add :data:`~platoon.tools.verdict.bounds.ERROR_RESOLUTION` (1e-12 m) to
each limit, float64's resolution of the error (``lyapunov``: ``√λmax`` times it to the
bound's ``√V``), and the value reported is at the step with the largest ratio; ``at`` is
the time of the first state (for ``input_bound``, the first step) where the limit was
exceeded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from msgspec.structs import replace as struct_replace

from platoon.protocol.scenario import Scenario
from platoon.protocol.trajectory import Trajectory
from platoon.tools.verdict import hypotheses
from platoon.tools.verdict.bounds import ERROR_RESOLUTION, LyapunovModel, lyapunov_model
from platoon.tools.verdict.certify import Certification, certify
from platoon.tools.verdict.claims import Claims, Published, claims_of
from platoon.tools.verdict.conformance import conformance
from platoon.tools.verdict.hypotheses import Hypotheses, Window, norms
from platoon.tools.verdict.records import Check
from platoon.tools.verdict.status import FAILED, NOT_APPLICABLE, NOT_EVALUATED, PASSED
from platoon.tools.verdict.world_checks import plant_check, sensors_check

#: The method name of a design nobody published (a log without the robot's gains message).
MISSING_DESIGN = "none (no gains message)"

__all__ = [
    "FAILED",
    "MISSING_DESIGN",
    "NOT_APPLICABLE",
    "NOT_EVALUATED",
    "PASSED",
    "Check",
    "DesignInfo",
    "RobotEvaluation",
    "evaluate_robot",
]


@dataclass(frozen=True)
class DesignInfo:
    """What one robot's agent published at start-up (its gains message), unparsed.

    ``law`` is the law its controller declares (``None``: its own, or not said).
    """

    method: str
    K: np.ndarray
    P: np.ndarray
    certificate: dict[str, Any]
    law: str | None = None

    @classmethod
    def missing(cls) -> DesignInfo:
        """A robot whose agent published nothing (a log without its gains message)."""
        nan = np.full((4, 4), np.nan)
        return cls(MISSING_DESIGN, nan[:2], nan, {})

    def published(self) -> Published:
        """The published design, parsed (:class:`platoon.tools.verdict.claims.Published`)."""
        if self.method == MISSING_DESIGN:
            return Published.missing()
        return Published.parse(self.method, self.K, self.P, self.certificate, self.law)


@dataclass
class _Tally:
    """Accumulates one check over windows: the worst ratio, first violation, coverage."""

    steps: int = 0
    worst: float = -math.inf
    value: float | None = None
    limit: float | None = None
    at: int | None = None
    last_limit: float | None = None

    def add(
        self,
        k0: int,
        values: np.ndarray,
        limits: np.ndarray | float,
        ratio: np.ndarray,
        steps: int | None = None,
    ) -> None:
        """Record states ``k0+1 …`` with their ``values``, ``limits`` and ``ratio = v/l``.

        ``steps`` is the number of the run's steps these values cover (default: one each).
        """
        if values.size == 0:
            return
        self.steps += values.size if steps is None else steps
        # A non-finite ratio (a NaN in a bound or a state) is a violation, never a pass.
        ratio = np.where(np.isfinite(ratio), ratio, np.inf)
        m = int(np.argmax(ratio))
        limits = np.broadcast_to(limits, values.shape)
        if ratio[m] > self.worst:
            self.worst = float(ratio[m])
            self.value = float(values[m])
            self.limit = float(limits[m])
        self.last_limit = float(limits[-1])
        over = np.flatnonzero(~(ratio <= 1.0))
        if over.size and self.at is None:
            self.at = k0 + 1 + int(over[0])

    def check(self, name: str, robot: str, ticks: int, dt: float, note: str, why_not: str) -> Check:
        if self.steps == 0:
            return Check(name, robot, NOT_EVALUATED, None, self.limit, 0.0, why_not)
        status = FAILED if self.at is not None else PASSED
        at = None if self.at is None else self.at * dt
        if at is not None:
            note = f"first violated at t = {at:.2f} s; " + note
        return Check(name, robot, status, self.value, self.limit, self.steps / ticks, note, at)


@dataclass(frozen=True)
class RobotEvaluation:
    """Everything the verdict found for one robot.

    Attributes
    ----------
    published : Published
        What its agent published.
    claims : Claims
        What it is checked against, and the law it is held to.
    certification : Certification
        The verdict's own certification of its design.
    hypotheses : Hypotheses
        Where the theorems' hypotheses held.
    checks : list of Check
        Its checks, in the order they are reported.
    """

    published: Published
    claims: Claims
    certification: Certification
    hypotheses: Hypotheses
    checks: list[Check]

    @property
    def no_claim(self) -> str | None:
        """Why the robot's design claims no guarantee, or ``None`` when it claims one."""
        if not self.published.present:
            return "no gains message was published: its design is unknown"
        if self.certification.claims_anything:
            return None
        method = self.published.method
        return f"its design ({method}) claims no guarantee: no decay rate alpha is claimed"


def evaluate_robot(
    scenario: Scenario,
    traj: Trajectory,
    robot_id: str,
    design: DesignInfo,
    *,
    lockstep: bool = True,
) -> RobotEvaluation:
    """Certify robot ``robot_id``'s design, check its law, and check every guarantee.

    Parameters
    ----------
    scenario : Scenario
        The scenario that was run.
    traj : Trajectory
        Its trajectory, with true errors and the measurement and reply records.
    robot_id : str
        Which robot.
    design : DesignInfo
        What its agent published.
    lockstep : bool
        The run was in lockstep (a string-stable follower must then feed forward its
        predecessor's answer to the tick handed to it, :mod:`.conformance`).
    """
    robot = scenario.robot(robot_id)
    published = design.published()
    claims = claims_of(robot, published)
    hyp = hypotheses.evaluate(scenario, traj, robot_id, claims.disturbance)
    # The world's own part, whatever the robot claims: it measured and moved as modelled.
    world = [sensors_check(scenario, traj, robot_id), plant_check(scenario, traj, robot_id)]
    if not published.present:  # nothing to certify or compute again: NOT VERIFIED
        cert = certify(replace(claims, alpha=None, derive_alpha=False), published, robot, 0.0)
        return RobotEvaluation(published, claims, cert, hyp, world)
    cert = certify(claims, published, robot, scenario.sensors.delta_e())
    checks = [_law_check(scenario, traj, robot_id, claims, published, lockstep), *world]
    if cert.claims_anything:
        checks.insert(0, _certificate_check(robot_id, cert))
    if cert.ok:
        checks += _guarantee_checks(scenario, traj, robot_id, published, cert, claims, hyp)
    return RobotEvaluation(published, claims, cert, hyp, checks)


def _certificate_check(robot_id: str, cert: Certification) -> Check:
    return Check(
        "certificate",
        robot_id,
        PASSED if cert.ok else FAILED,
        None,
        None,
        1.0,
        cert.note,
        None if cert.ok else 0.0,
    )


def _law_check(
    scenario: Scenario,
    traj: Trajectory,
    robot_id: str,
    claims: Claims,
    published: Published,
    lockstep: bool,
) -> Check:
    """The ``conformance`` check: every reply computed again under the robot's law."""
    if claims.law is None:
        return Check(
            "conformance",
            robot_id,
            NOT_APPLICABLE,
            None,
            None,
            0.0,
            f"not applicable: own law ({claims.law_reason})",
        )
    held = f"held to the {claims.law} law: {claims.law_reason}"
    if published.problem:
        return Check(
            "conformance",
            robot_id,
            NOT_EVALUATED,
            None,
            1.0,
            0.0,
            f"its law cannot be computed again: {published.problem}; {held}",
        )
    res = conformance(
        scenario, traj, robot_id, claims.law, published.K, published.P, lockstep=lockstep
    )
    dt = scenario.sim.dt
    coverage = res.checked / traj.ticks if traj.ticks else 0.0
    if res.first is not None:
        at = res.first * dt
        note = (
            f"first violated at t = {at:.2f} s: {res.problem}; {res.bad} of {res.checked} "
            f"replies do not conform; {held}"
        )
        return Check("conformance", robot_id, FAILED, res.ratio, 1.0, coverage, note, at)
    if res.checked == 0:
        return Check(
            "conformance",
            robot_id,
            NOT_EVALUATED,
            None,
            1.0,
            0.0,
            f"no recorded reply to compute again; {held}",
        )
    note = (
        f"max |sent - computed|/tolerance over {res.checked} replies, each computed again "
        f"from the measurement it answers; {held}"
    )
    return Check("conformance", robot_id, PASSED, res.ratio, 1.0, coverage, note)


def _guarantee_checks(
    scenario: Scenario,
    traj: Trajectory,
    robot_id: str,
    published: Published,
    cert: Certification,
    claims: Claims,
    hyp: Hypotheses,
) -> list[Check]:
    """The checks of every guarantee the certified design gives, on this run."""
    assert cert.alpha is not None
    model = lyapunov_model(scenario, traj, robot_id, published.K, cert.P, cert.alpha, cert.b)
    ctx = _Context(scenario, traj, robot_id, published, cert, claims, hyp, model)
    checks = [ctx.lyapunov_and_decay()]
    if cert.noise_bound is not None and scenario.sensors.delta_e() > 0.0:
        checks.append(ctx.noise_bound(cert.noise_bound))
    if cert.eta is not None:
        checks += ctx.feedback_and_input(cert.eta)
    return checks


@dataclass
class _Context:
    scenario: Scenario
    traj: Trajectory
    robot_id: str
    published: Published
    cert: Certification
    claims: Claims
    hyp: Hypotheses
    model: LyapunovModel

    def __post_init__(self) -> None:
        i = self.traj.column(self.robot_id)
        self.err = self.traj.error[:, i, :]
        self.V = self.model.V(self.err)
        self.root = np.sqrt(np.maximum(self.V, 0.0))  # √V, clipped at round-off below 0
        self.dt = self.scenario.sim.dt
        self.ticks = self.traj.ticks
        self.why_not = "the hypotheses never held: " + self.hyp.why_not()
        self.terms = ", ".join(self.model.terms) or "none"

    def _done(self, tally: _Tally, name: str, note: str, why_not: str | None = None) -> Check:
        return tally.check(name, self.robot_id, self.ticks, self.dt, note, why_not or self.why_not)

    def _coverage_note(self) -> str:
        return f"{len(self.hyp.windows)} window(s) covering {self.hyp.coverage:.1%} of the run"

    def lyapunov(self) -> Check:
        """``V(t_{k+1})`` against the smaller comparison bound, on every window."""
        m, tally, root = self.model, _Tally(), self.root
        for w in self.hyp.windows:
            # Two valid bounds on V(t_{k+1}): the comparison restarted at t_k (one step,
            # catches a jump at once) and from the window's start (accumulates the decay
            # that one step cannot see near the residual set); the smaller is enforced.
            k = np.arange(w.start, w.end)
            step = m.step(k, root[w.start : w.end], self.dt) ** 2
            whole = m.comparison(w, float(self.V[w.start]), self.dt)[1:]
            bound = np.minimum(step, whole)
            ratio = self.V[w.start + 1 : w.end + 1] / (np.sqrt(bound) + m.root_floor) ** 2
            tally.add(w.start, ratio, 1.0, ratio)
        note = (
            f"max V(t)/bound, V = e'Pe, the bound from V(t_k) one step back and from the "
            f"window's start, every step of "
            f"{self._coverage_note()}; alpha = {m.alpha:.4g}; terms: {self.terms}"
        )
        return self._done(tally, "lyapunov", note)

    def lyapunov_and_decay(self) -> Check:
        """The ``lyapunov`` check, with the paper's norm envelope (``decay``) in it.

        The envelope ``‖e(t)‖ ≤ √κ e^{−α(t−t₀)/2}‖e(t₀)‖ + …`` follows from the bound
        ``lyapunov`` enforces from the window's start, so it is not a guarantee of its own:
        its largest ratio is reported in the check (``envelope_ratio``), and were it ever
        above 1 the check would fail with it.
        """
        lyap, env = self.lyapunov(), self.decay()
        extra = {"envelope_ratio": env.value, "kappa": self.model.lam_max / self.model.lam_min}
        if env.status == FAILED and lyap.status != FAILED:
            return struct_replace(lyap, status=FAILED, at=env.at, note=env.note, **extra)
        return struct_replace(lyap, **extra)

    def decay(self) -> Check:
        """``‖e(t)‖`` against the ``√κ`` envelope from each window's start."""
        m, tally = self.model, _Tally()
        e = norms(self.err)
        for w in self.hyp.windows:
            y = m.comparison(w, m.lam_max * float(e[w.start]) ** 2, self.dt)
            env = np.sqrt(y[1:] / m.lam_min)
            v = e[w.start + 1 : w.end + 1]
            tally.add(w.start, v / env, 1.0, v / (env + ERROR_RESOLUTION))
        kappa = m.lam_max / m.lam_min
        note = (
            f"max ||e(t)||/envelope (sqrt(kappa) form, kappa = {kappa:.4g}) "
            f"on {self._coverage_note()}"
        )
        return self._done(tally, "decay", note)

    def _tracked(
        self, w: Window, enter: np.ndarray, level: np.ndarray, restart: bool
    ) -> tuple[int, np.ndarray]:
        """The first state ``j`` of ``w`` with ``enter[j]``, and the bound on ``√V`` after it.

        From ``√V(t_j) ≤ level[j]`` :meth:`LyapunovModel.carry` carries the bound forward
        (restarting it in smaller invariant sets the state enters, with ``restart``).
        Returns ``(-1, [])`` when no state enters.
        """
        idx = np.flatnonzero(enter[:-1])  # a window's last state starts no step
        if not idx.size:
            return -1, np.empty(0)
        j0 = w.start + int(idx[0])
        root = self.root[j0 : w.end] if restart else None
        j = int(idx[0])
        return j, self.model.carry(j0, w.end, float(level[j]), self.dt, root)

    def noise_bound(self, certified_bound: float) -> Check:
        """``‖e‖`` within the invariant level set once ``√V`` has entered it."""
        m, tally = self.model, _Tally()
        e = norms(self.err)
        nominal = math.sqrt(m.c_sensors / (m.alpha * m.lam_min))
        closest = math.inf
        for w in self.hyp.windows:
            root = self.root[w.start : w.end + 1]
            xs = np.append(m.invariant(slice(w.start, w.end)), np.inf)
            closest = min(closest, float(np.min(root[:-1] / xs[:-1])))
            # Inside the invariant level set at t_j: from there the set's radius, carried
            # forward step by step, bounds sqrt(V), hence ||e||.
            j, bound = self._tracked(w, root <= xs, xs, restart=True)
            if j < 0:
                continue
            limit = bound / math.sqrt(m.lam_min)
            v = e[w.start + j + 1 : w.end + 1]
            tally.add(w.start + j, v, limit, v / (limit + ERROR_RESOLUTION))
        note = (
            f"max ||e||/limit once V entered its invariant level set; the limit is the "
            f"set's radius: the sensors' {nominal:.4g} (certificate: {certified_bound:.4g}) "
            f"plus the sampled-data and offset allowances ({self.terms})"
        )
        why = (
            "V never entered its invariant level set on any window "
            f"(closest sqrt(V)/x* = {closest:.3g})"
            if self.hyp.windows
            else self.why_not
        )
        check = self._done(tally, "noise_bound", note, why)
        return struct_replace(check, certificate=certified_bound, final_limit=tally.last_limit)

    def feedback_and_input(self, eta: float) -> list[Check]:
        """Theorem 2/5 on the steps where ``E = {V ≤ 1}`` is entered and stays invariant."""
        K = self.published.K
        fb, ub = _Tally(), _Tally()
        u_limit, u = self._input()
        for w in self.hyp.windows:
            k0 = w.start
            while k0 < w.end:
                sub = Window(k0, w.end)
                root = self.root[k0 : w.end + 1]
                # E = {V <= 1}: entered at t_j, it stays invariant while the bound carried
                # forward from sqrt(V) <= 1 stays <= 1; then it is re-entered, if ever.
                j, bound = self._tracked(sub, root <= 1.0, np.ones(root.size), restart=False)
                if j < 0:
                    break
                inside = np.flatnonzero(bound > 1.0)
                stop = int(inside[0]) if inside.size else bound.size
                first = k0 + j
                kv = norms(self.err[first : first + 1 + stop] @ K.T)  # the entry state too
                fb.add(first - 1, kv, eta, kv / eta, steps=stop)
                uk = u[first : first + stop]
                ub.add(first - 1, uk, u_limit, uk / u_limit)
                end = first + stop
                if stop == bound.size and end < self.ticks and self._only_dependent_fail(end):
                    # Still inside E when a hypothesis its own error decides fails (it
                    # saturates): the theorem bounds the law's request there, so the
                    # request is checked against the same limit.
                    ur = self._requested(end)
                    ub.add(end - 1, ur, u_limit, ur / u_limit)
                k0 = end + 1
        why = (
            "E = {V <= 1} was never entered while invariant on a window (V > 1, or the "
            "noise, robust, offset and sampled-data terms too large)"
            if self.hyp.windows
            else self.why_not
        )
        return [
            self._done(
                fb,
                "feedback_bound",
                f"max ||K e|| on the true error while E = {{V <= 1}} is invariant; "
                f"{self._coverage_note()}",
                why,
            ),
            self._done(
                ub,
                "input_bound",
                "max ||u|| applied (the robot's Cartesian acceleration, less what the law "
                "feeds forward) on the same steps, and requested where E is left by "
                "saturation; limit eta + sigma + ||K|| sqrt(Delta_e) = "
                f"{u_limit:.4g}",
                why,
            ),
        ]

    def _only_dependent_fail(self, k: int) -> bool:
        """Over step ``k`` only hypotheses of :data:`hypotheses.DEPENDENT` fail."""
        holds = self.hyp.holds
        others = [h for h in hypotheses.HYPOTHESES if h not in hypotheses.DEPENDENT]
        return all(bool(holds[h][k]) for h in others) and not self.hyp.ok[k]

    def _requested(self, k: int) -> np.ndarray:
        """``‖u‖`` of the command requested over step ``k`` (before any saturation), less
        what the law feeds forward: the map of theory.md §2 undone with ``v_eff``."""
        i = self.traj.column(self.robot_id)
        robot = self.scenario.robot(self.robot_id)
        a, w = self.traj.requested[k, i]
        th, v = self.traj.state[k, i, 2:4]
        v_eff = math.copysign(max(abs(v), robot.v_min), v if v != 0.0 else 1.0)
        c, s = math.cos(th), math.sin(th)
        lat = w * v_eff
        u = np.array([c * a - s * lat, s * a + c * lat])
        if self.model.feedforward is not None:
            u = u - self.model.feedforward[k]
        if self.claims.disturbance == "unannounced" and not robot.is_leader:
            u = u - hypotheses.fed_forward(self.traj, i)[k]
        return np.array([float(np.hypot(*u))])

    def _input(self) -> tuple[float, np.ndarray]:
        """Theorem 5's limit on ``‖u‖`` and the applied ``u`` per step, less what the law
        feeds forward: ``a_r``, ``d̈``, and the predecessor's command it added."""
        robot = self.scenario.robot(self.robot_id)
        i = self.traj.column(self.robot_id)
        applied = self.traj.accel[:, i, :]
        if self.model.feedforward is not None:  # a_r, or d̈ (sampled once, in the model)
            applied = applied - self.model.feedforward[:-1]
        if self.claims.disturbance == "unannounced" and not robot.is_leader:
            applied = applied - hypotheses.fed_forward(self.traj, i)
        eta = float(self.cert.eta)  # type: ignore[arg-type]
        limit = eta + float(np.linalg.norm(self.published.K, 2)) * math.sqrt(
            self.scenario.sensors.delta_e()
        )
        if not robot.is_leader:
            limit += robot.sigma
        return limit, norms(applied)
