"""What a robot's design claims, and which law it is held to (docs/verdicts.md).

The verdict never takes a controller's word about itself. It reads two things:

- the **published** design (:class:`Published`): the gains message's ``K``, ``P``, the
  law the controller declares, and its certificate's numbers, parsed once and checked
  for shape and finiteness, never believed;
- the **claims** (:class:`Claims`): what the run must be checked against. A robot whose
  scenario entry names no controller, or names a built-in one, runs the scenario's
  design: its claims are the scenario's ``[robot.design]`` (``α``, ``η``, ``μ₁``, ``μ₂``,
  ``b``, a pinned ``K``), whatever program actually ran it and whatever its certificate
  says. A user's controller designs its own gains: its claims are its certificate's
  numbers, which :mod:`platoon.tools.verdict.certify` then checks.

The law a robot is held to (:attr:`Claims.law`) follows the same rule: the paper's law for
a robot without ``controller``, a built-in class's declaration for a built-in, and the
declaration published in the gains message for a user's class (docs/controllers.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from platoon.agents import builtin
from platoon.protocol.constants import BUILTIN_LAWS, LAW_PAPER, LAW_STRING_STABLE
from platoon.protocol.scenario import (
    DecayDesign,
    GainSpec,
    InputBoundDesign,
    NoiseDesign,
    Robot,
)

__all__ = [
    "CLAIMED_PARAMETERS",
    "Claims",
    "Published",
    "claims_of",
    "law_of",
]

#: The design parameters a claim may hold, in the order they are reported.
CLAIMED_PARAMETERS: tuple[str, ...] = ("alpha", "eta", "mu1", "mu2", "b")

#: What Assumption 2 bounds under each built-in law (theory-notes §14).
_DISTURBANCE = {LAW_PAPER: "acceleration", LAW_STRING_STABLE: "unannounced"}

_BUILTIN_MODULE = builtin.__name__


def _number(value: Any) -> float | None:
    """``value`` as a float if it is a real number (not a bool), else ``None``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value)


@dataclass(frozen=True)
class Published:
    """A robot's design as its agent published it (the gains message), parsed once.

    Attributes
    ----------
    method : str
        The design's name.
    K, P : ndarray
        The published gain (2×4) and Lyapunov matrix (4×4), as float64.
    law : str or None
        The law the controller declares it runs (``None``: its own, or not said).
    numbers : dict
        The certificate's ``alpha``, ``eta``, ``mu1``, ``mu2``, ``b`` and ``noise_bound``
        that are real numbers (a missing or non-numeric one is absent).
    certified : bool
        The certificate's own ``certified`` flag: reported, never used.
    disturbance : str
        The certificate's ``disturbance``: what Assumption 2 bounds, for a user's law.
    problem : str
        Why ``K`` or ``P`` cannot be used (not finite, wrong shape, a non-numeric entry of
        the certificate), or ``""``.
    present : bool
        A gains message was published at all.
    """

    method: str
    K: np.ndarray
    P: np.ndarray
    law: str | None
    numbers: Mapping[str, float]
    certified: bool
    disturbance: str
    problem: str = ""
    present: bool = True

    @classmethod
    def parse(
        cls, method: str, K: Any, P: Any, certificate: Mapping[str, Any], law: str | None
    ) -> Published:
        """The published design from the gains message's fields (or a design's)."""
        problem = ""
        try:
            k = np.array(K, dtype=np.float64)
            p = np.array(P, dtype=np.float64)
        except (TypeError, ValueError):
            k, p = np.full((2, 4), np.nan), np.full((4, 4), np.nan)
            problem = "the published K or P is not numeric"
        if not problem and (k.shape != (2, 4) or p.shape != (4, 4) or not np.all(np.isfinite(k))):
            problem = "the published K is not a finite 2x4 matrix"
        numbers: dict[str, float] = {}
        for name in (*CLAIMED_PARAMETERS, "noise_bound"):
            raw = certificate.get(name)
            x = _number(raw)
            if raw is not None and (x is None or not math.isfinite(x)):
                problem = problem or f"the certificate's {name} is not a finite number ({raw!r})"
            elif x is not None:
                numbers[name] = x
        disturbance = certificate.get("disturbance", "acceleration")
        return cls(
            method=method,
            K=k,
            P=p,
            law=law if law in BUILTIN_LAWS else None,
            numbers=numbers,
            certified=certificate.get("certified") is True,
            disturbance=disturbance if isinstance(disturbance, str) else "acceleration",
            problem=problem,
        )

    @classmethod
    def missing(cls) -> Published:
        """A robot whose agent published no gains message (a log without one)."""
        nan = np.full((4, 4), np.nan)
        return cls(
            method="none (no gains message)",
            K=nan[:2],
            P=nan,
            law=None,
            numbers={},
            certified=False,
            disturbance="acceleration",
            problem="no gains message was published",
            present=False,
        )


@dataclass(frozen=True)
class Claims:
    """What robot's run is checked against.

    Attributes
    ----------
    law : str or None
        The built-in law the robot is held to (law conformance), or ``None``: its own.
    law_reason : str
        Why: "the scenario names no controller", "controller … declares it", ….
    source : {"scenario", "certificate"}
        Where the design parameters come from.
    alpha, eta, mu1, mu2, b : float or None
        The claimed parameters; ``alpha`` ``None`` with :attr:`derive_alpha`: the verdict
        finds the largest ``α`` the gain certifies.
    derive_alpha : bool
        A gain design that states no ``α``: every stabilising gain is checked at the
        largest decay rate it certifies.
    pinned_K : ndarray or None
        The scenario's pinned gain (``method = "gain"``), which the agent must run.
    disturbance : {"acceleration", "unannounced"}
        What Assumption 2 bounds (the string-stable law: the unannounced part).
    """

    law: str | None
    law_reason: str
    source: str
    alpha: float | None
    eta: float | None
    mu1: float | None
    mu2: float | None
    b: float | None
    derive_alpha: bool
    pinned_K: np.ndarray | None
    disturbance: str

    @property
    def claims_anything(self) -> bool:
        """A decay rate is claimed or is to be derived."""
        return self.alpha is not None or self.derive_alpha

    def parameters(self) -> dict[str, float]:
        """The claimed parameters that are set."""
        return {n: v for n in CLAIMED_PARAMETERS if (v := getattr(self, n)) is not None}


def law_of(robot: Robot, published: Published) -> tuple[str | None, str]:
    """The built-in law robot ``robot`` is held to, and why (docs/verdicts.md)."""
    ref = robot.controller
    if ref is None:
        return LAW_PAPER, "the scenario names no controller: the paper's law"
    module, _, name = ref.rpartition(":")
    if module == _BUILTIN_MODULE:
        cls = getattr(builtin, name, None)
        law = getattr(cls, "declared_law", None)
        return law, f"the built-in controller {name} runs it"
    if published.law is not None:
        return published.law, f"its controller {ref} declares it"
    return None, f"its controller {ref} declares no built-in law"


def _from_scenario(robot: Robot) -> dict[str, Any]:
    spec = robot.design
    out: dict[str, Any] = dict.fromkeys(CLAIMED_PARAMETERS)
    out["derive_alpha"] = False
    out["pinned_K"] = None
    if isinstance(spec, DecayDesign):
        out["alpha"] = spec.alpha
    elif isinstance(spec, InputBoundDesign):
        out.update(alpha=spec.alpha, eta=spec.eta, mu1=spec.mu1, mu2=spec.mu2, b=spec.b)
    elif isinstance(spec, NoiseDesign):
        out.update(alpha=spec.alpha, b=spec.b)
    elif isinstance(spec, GainSpec):
        out.update(alpha=spec.alpha, eta=spec.eta, mu1=spec.mu1, mu2=spec.mu2, b=spec.b)
        out["pinned_K"] = np.array(spec.K, dtype=np.float64)
        out["derive_alpha"] = spec.alpha is None
    return out


def claims_of(robot: Robot, published: Published) -> Claims:
    """What robot ``robot``'s run is checked against, given what its agent published."""
    law, why = law_of(robot, published)
    builtin_design = robot.controller is None or robot.controller.startswith(_BUILTIN_MODULE + ":")
    if builtin_design and robot.design is not None:
        params = _from_scenario(robot)
        source = "scenario"
    else:
        nums = published.numbers
        params = {n: nums.get(n) for n in CLAIMED_PARAMETERS}
        params["pinned_K"] = None
        params["derive_alpha"] = params["alpha"] is None and published.method == "gain"
        source = "certificate"
    disturbance = _DISTURBANCE.get(law or "", published.disturbance)
    return Claims(law=law, law_reason=why, source=source, disturbance=disturbance, **params)
