"""The TOML scenario schema: what a run simulates, read once and validated up front.

A scenario file names the robots, their start states, the leader's reference, each
follower's desired offset, the sensor noise, the world limits and, for every robot, how
its gain is obtained. ``docs/scenarios.md`` documents every field; this module is the
schema itself. Every model is frozen and rejects unknown keys.

Use :func:`load_scenario` (a file) or :func:`parse_scenario` (a string). Any problem with
the input raises :class:`~platoon.protocol.errors.ScenarioError` with a one-line message
``<file>: <field path>: <what is wrong>``, for example::

    scenarios/x.toml: robot[1] (f1).follows: 'ghost' names no robot (ids: leader, f1)

Examples
--------
>>> scn = parse_scenario('''
... schema = 1
... name = "demo"
... [sim]
... dt = 0.01
... duration = 1.0
... seed = 0
... [[robot]]
... id = "leader"
... start = { x = 0.0, y = 0.0 }
... reference = { kind = "ramp", start = [0.0, 0.0], velocity = [0.4, 0.4] }
... design = { method = "noise", alpha = 0.04, b = 1.55 }
... ''', "demo.toml")
>>> scn.leader.id, scn.ticks
('leader', 100)
"""

from __future__ import annotations

import difflib
import functools
import itertools
import math
import os
import re
import tomllib
from collections.abc import Mapping, Sequence
from typing import Annotated, Any, Literal, Self, get_args

from pydantic import (
    BaseModel,
    Field,
    Strict,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from platoon.protocol.constants import (
    DEFAULT_ACCEL_LIMIT,
    DEFAULT_LMI_MARGIN,
    DEFAULT_OMEGA_LIMIT,
    DEFAULT_RHO,
    DEFAULT_SPEED_LIMIT,
    DEFAULT_V_MIN,
    NORMAL_NOISE_SIGMAS,
    SCENARIO_SCHEMA_VERSION,
)
from platoon.protocol.errors import ScenarioError
from platoon.protocol.faults import (
    ALL_ROBOTS,
    LINK_KINDS,
    PROCESS_KINDS,
    Fault,
    LinkFault,
    ProcessFault,
    fault_span_ticks,
    scheduled_fault_name,
    tick_of,
)
from platoon.protocol.keys import SEGMENT_PATTERN
from platoon.protocol.requirements import Requirement, StlRequirement, requirement_name
from platoon.protocol.schema_base import CONTEXT_TOML as _CONTEXT_TOML
from platoon.protocol.schema_base import FieldError as _FieldError
from platoon.protocol.schema_base import (
    FiniteFloat,
    NonNegativeFloat,
    PositiveFloat,
    Row4,
    Vec2,
)
from platoon.protocol.schema_base import SchemaModel as _Model
from platoon.protocol.schema_base import reject_python_names as _reject_python_names

__all__ = [
    "ROBOT_ID_PATTERN",
    "CircleRef",
    "ConstantOffset",
    "DecayDesign",
    "Design",
    "ExponentialOffset",
    "GainSpec",
    "InputBoundDesign",
    "LemniscateRef",
    "Limits",
    "NoNoise",
    "Noise",
    "NoiseDesign",
    "NormalNoise",
    "Offset",
    "RampRef",
    "Reference",
    "Robot",
    "Scenario",
    "Sensors",
    "Sim",
    "Start",
    "UniformNoise",
    "WaypointsRef",
    "describe_validation_error",
    "load_scenario",
    "parse_design",
    "parse_fault",
    "parse_scenario",
    "scenario_with_overrides",
]

#: A robot id becomes a Zenoh key segment, so it is restricted to these characters.
ROBOT_ID_PATTERN = SEGMENT_PATTERN


# ---------------------------------------------------------------------------------------
# Simulation, limits
# ---------------------------------------------------------------------------------------


class Sim(_Model):
    """The ``[sim]`` table: time step, length and seed of a run.

    Attributes
    ----------
    dt : float
        World step, s (> 0). Commands are held constant over a step.
    duration : float
        Length of the run, s (> 0, at least one step).
    seed : int
        Seed of every random stream of the run (>= 0).
    """

    dt: PositiveFloat
    duration: PositiveFloat
    seed: Annotated[int, Strict(), Field(ge=0)]

    @model_validator(mode="after")
    def _at_least_one_tick(self) -> Self:
        if self.duration / self.dt < 1.0 - 1e-9:
            raise _FieldError(
                "duration", f"must be at least one step dt ({self.dt!r}), got {self.duration!r}"
            )
        return self


class Limits(_Model):
    """The ``[limits]`` table: actuator limits the world enforces.

    Attributes
    ----------
    accel : float
        ``|a|`` limit, m/s² (> 0).
    omega : float
        ``|ω|`` limit, rad/s (> 0).
    speed : float
        ``|v|`` limit, m/s (> 0).
    """

    accel: PositiveFloat = DEFAULT_ACCEL_LIMIT
    omega: PositiveFloat = DEFAULT_OMEGA_LIMIT
    speed: PositiveFloat = DEFAULT_SPEED_LIMIT


# ---------------------------------------------------------------------------------------
# Noise
# ---------------------------------------------------------------------------------------


class NoNoise(_Model):
    """No noise: ``{ dist = "none" }``."""

    dist: Literal["none"] = "none"

    def bound(self) -> float:
        """Return the bound on ``|δ|`` of one component: 0."""
        return 0.0


class UniformNoise(_Model):
    """Noise uniform on ``[low, high)``, drawn independently for each component.

    Attributes
    ----------
    low, high : float
        Interval ends (``high >= low``). The paper's noise is ``U(0, h)``, not zero-mean.
    """

    dist: Literal["uniform"]
    low: FiniteFloat
    high: FiniteFloat

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.high < self.low:
            raise _FieldError("high", f"must be >= low ({self.low!r}), got {self.high!r}")
        return self

    def bound(self) -> float:
        """Return the bound on ``|δ|`` of one component: ``max(|low|, |high|)``."""
        return max(abs(self.low), abs(self.high))


class NormalNoise(_Model):
    """Gaussian noise ``N(mean, std²)``, drawn independently for each component.

    Attributes
    ----------
    std : float
        Standard deviation (>= 0).
    mean : float
        Mean, default 0.
    """

    dist: Literal["normal"]
    std: NonNegativeFloat
    mean: FiniteFloat = 0.0

    def bound(self) -> float:
        """Return the nominal bound on ``|δ|``: ``NORMAL_NOISE_SIGMAS * std + |mean|``.

        Normal noise is unbounded; this bound is exceeded with small probability.
        """
        return NORMAL_NOISE_SIGMAS * self.std + abs(self.mean)


#: A noise model, chosen by ``dist``.
Noise = Annotated[NoNoise | UniformNoise | NormalNoise, Field(discriminator="dist")]


class Sensors(_Model):
    """The ``[sensors]`` table: the noise added to each measured quantity.

    Attributes
    ----------
    position : Noise
        Added to each component of the measured position (absolute for the leader,
        relative to the predecessor for a follower).
    velocity : Noise
        Added to each component of the measured Cartesian velocity.
    heading : Noise
        Added to the robot's own heading (odometry).
    speed : Noise
        Added to the robot's own speed (odometry).
    """

    position: Noise = NoNoise()
    velocity: Noise = NoNoise()
    heading: Noise = NoNoise()
    speed: Noise = NoNoise()

    def delta_e(self) -> float:
        r"""Return the bound :math:`\Delta_e = \max \|\delta\|^2` on the error noise.

        The error noise is the 4-vector of position (2) and velocity (2) noise:

        .. math:: \Delta_e = 2 b_p^2 + 2 b_v^2

        where :math:`b_p`, :math:`b_v` bound one component of the position and velocity
        noise (``bound()`` of each model). Heading and speed noise are not included.

        Returns
        -------
        float
            :math:`\Delta_e`, in the units of ``‖e‖²``.

        References
        ----------
        theory.md §3, Lemma 1.
        """
        bp = self.position.bound()
        bv = self.velocity.bound()
        return 2.0 * bp * bp + 2.0 * bv * bv

    @property
    def is_noise_free(self) -> bool:
        """Whether every quantity has ``dist = "none"``."""
        return all(
            isinstance(n, NoNoise) for n in (self.position, self.velocity, self.heading, self.speed)
        )


# ---------------------------------------------------------------------------------------
# References (leader)
# ---------------------------------------------------------------------------------------


class CircleRef(_Model):
    """Circle ``center + radius·(cos(ωt + phase), sin(ωt + phase))``.

    Attributes
    ----------
    center : tuple of float
        Centre ``(x, y)``, m.
    radius : float
        Radius, m (> 0).
    omega : float
        Angular rate, rad/s (nonzero; negative turns clockwise).
    phase : float
        Angle at ``t = 0``, rad.
    """

    kind: Literal["circle"]
    center: Vec2
    radius: PositiveFloat
    omega: FiniteFloat
    phase: FiniteFloat = 0.0

    @field_validator("omega")
    @classmethod
    def _nonzero(cls, v: float) -> float:
        if v == 0.0:
            raise ValueError("must be nonzero")
        return v


class RampRef(_Model):
    """Straight line at constant velocity: ``start + velocity·t``.

    Attributes
    ----------
    start : tuple of float
        Position at ``t = 0``, m.
    velocity : tuple of float
        Velocity ``(vx, vy)``, m/s.
    """

    kind: Literal["ramp"]
    start: Vec2
    velocity: Vec2


class LemniscateRef(_Model):
    r"""Lemniscate of Gerono (a figure eight), with :math:`\vartheta = \omega t + \varphi`.

    .. math:: p(t) = c + a\,\bigl(\sin\vartheta,\ \tfrac12 \sin 2\vartheta\bigr)

    It crosses itself at ``c``, where it is at ``t = 0`` when ``phase = 0``, heading
    along ``(1, 1)/√2`` for ``ω > 0``. ``platoon.agents.references.Lemniscate`` evaluates it.

    Attributes
    ----------
    center : tuple of float
        Centre ``c`` (the crossing point), m.
    size : float
        Half-width ``a``: the curve spans ``|x − c_x| ≤ a``, ``|y − c_y| ≤ a/2``, m (> 0).
    omega : float
        Rate of the parameter ϑ, rad/s (nonzero); one lap takes ``2π/|ω|``.
    phase : float
        Parameter ϑ at ``t = 0``, rad.
    """

    kind: Literal["lemniscate"]
    center: Vec2
    size: PositiveFloat
    omega: FiniteFloat
    phase: FiniteFloat = 0.0

    @field_validator("omega")
    @classmethod
    def _nonzero(cls, v: float) -> float:
        if v == 0.0:
            raise ValueError("must be nonzero")
        return v


class WaypointsRef(_Model):
    """Smooth path through ``points`` travelled at (about) constant ``speed``.

    ``platoon.agents.references.Waypoints`` fits a natural cubic spline through the points
    against chord length and re-times it by ``s = speed·t``; after the last point the
    reference continues along the end tangent.

    Attributes
    ----------
    points : tuple of tuple of float
        At least two points; consecutive points must differ.
    speed : float
        Path speed (chord length per second), m/s (> 0).
    """

    kind: Literal["waypoints"]
    points: Annotated[tuple[Vec2, ...], Field(min_length=2)]
    speed: PositiveFloat

    @model_validator(mode="after")
    def _distinct(self) -> Self:
        for i in range(1, len(self.points)):
            if self.points[i] == self.points[i - 1]:
                raise _FieldError(
                    f"points[{i}]",
                    f"{list(self.points[i])} repeats points[{i - 1}] "
                    "(consecutive points must differ)",
                )
        return self


#: A leader reference, chosen by ``kind``.
Reference = Annotated[
    CircleRef | RampRef | LemniscateRef | WaypointsRef, Field(discriminator="kind")
]

# ---------------------------------------------------------------------------------------
# Offsets (followers)
# ---------------------------------------------------------------------------------------


class ConstantOffset(_Model):
    """Constant desired offset ``d(t) = value`` of a follower from its predecessor.

    Attributes
    ----------
    value : tuple of float
        ``(d_x, d_y)`` = follower position minus predecessor position, m.
    """

    kind: Literal["constant"]
    value: Vec2


class ExponentialOffset(_Model):
    """Offset ``d(t) = to + (from − to)·e^{−rate·t}`` (a stable exosystem, Assumption 1).

    Attributes
    ----------
    from_ : tuple of float
        ``d(0)``, m. TOML key ``from``.
    to : tuple of float
        ``d(∞)``, m.
    rate : float
        Decay rate λ, 1/s (> 0).
    """

    kind: Literal["exponential"]
    from_: Vec2 = Field(alias="from")
    to: Vec2
    rate: PositiveFloat

    @model_validator(mode="before")
    @classmethod
    def _toml_keys(cls, data: Any, info: ValidationInfo) -> Any:
        return _reject_python_names(data, info, {"from_": "from"})


#: A follower offset, chosen by ``kind``.
Offset = Annotated[ConstantOffset | ExponentialOffset, Field(discriminator="kind")]

# ---------------------------------------------------------------------------------------
# Designs (how each robot's gain K is obtained)
# ---------------------------------------------------------------------------------------


class DecayDesign(_Model):
    """Theorem 1: decay rate α only.

    Attributes
    ----------
    alpha : float
        ``V̇ ≤ −αV``; the error norm decays at α/2 (> 0).
    margin : float
        Strict LMIs ``X < 0`` are solved as ``X ≤ −margin·I`` (> 0).
    """

    method: Literal["decay"]
    alpha: PositiveFloat
    margin: PositiveFloat = DEFAULT_LMI_MARGIN


class InputBoundDesign(_Model):
    """Theorem 2: decay α and ``‖K e‖ < η`` on the box ``|e_p| ≤ μ₁``, ``|e_v| ≤ μ₂``.

    Attributes
    ----------
    alpha : float
        Decay rate (> 0).
    eta : float
        Bound on the feedback norm ``‖K e‖`` (> 0).
    mu1 : float
        Bound on each position error component at the start (> 0).
    mu2 : float
        Bound on each velocity error component at the start (> 0).
    b : float or None
        Also certify the noise LMI with this weight, jointly with the input bound (> 0);
        the design then has a steady-state noise bound.
    margin : float
        LMI margin (> 0).
    """

    method: Literal["input-bound"]
    alpha: PositiveFloat
    eta: PositiveFloat
    mu1: PositiveFloat
    mu2: PositiveFloat
    b: PositiveFloat | None = None
    margin: PositiveFloat = DEFAULT_LMI_MARGIN


class NoiseDesign(_Model):
    """Noise design (theory.md §3): decay α and noise weight b, minimising κ(R).

    Attributes
    ----------
    alpha : float
        Decay rate (> 0).
    b : float
        Weight of the noise term ``b δᵀQδ`` (> 0).
    margin : float
        LMI margin (> 0).
    """

    method: Literal["noise"]
    alpha: PositiveFloat
    b: PositiveFloat
    margin: PositiveFloat = DEFAULT_LMI_MARGIN


class GainSpec(_Model):
    """A pinned gain ``K`` (e.g. the paper's printed one), optionally to be certified.

    The optional parameters say which guarantee to check the given ``K`` against:
    ``alpha`` alone (Theorem 1), ``alpha`` with ``eta``, ``mu1``, ``mu2`` (Theorem 2),
    ``alpha`` with ``b`` (noise bound).

    Attributes
    ----------
    K : tuple of tuple of float
        The 2×4 gain of ``u = K e + ...`` (sign convention ``u = +K e``).
    alpha : float or None
        Decay rate to certify (> 0).
    eta, mu1, mu2 : float or None
        Input-bound parameters to certify (> 0); all three or none, and they need
        ``alpha``.
    b : float or None
        Noise weight to certify (> 0); needs ``alpha``.
    margin : float
        LMI margin of the certification (> 0).
    """

    method: Literal["gain"]
    K: tuple[Row4, Row4]
    alpha: PositiveFloat | None = None
    eta: PositiveFloat | None = None
    mu1: PositiveFloat | None = None
    mu2: PositiveFloat | None = None
    b: PositiveFloat | None = None
    margin: PositiveFloat = DEFAULT_LMI_MARGIN

    @field_validator("K", mode="before")
    @classmethod
    def _shape(cls, v: Any) -> Any:
        if isinstance(v, Sequence) and not isinstance(v, str):
            rows = list(v)
            lengths = [
                len(r) if isinstance(r, Sequence) and not isinstance(r, str) else None for r in rows
            ]
            if len(rows) != 2 or any(n != 4 for n in lengths):
                shape = ", ".join("?" if n is None else str(n) for n in lengths)
                raise ValueError(
                    f"must be a 2x4 matrix (2 rows of 4 numbers), got {len(rows)} row(s) "
                    f"of length [{shape}]"
                )
        return v

    @model_validator(mode="after")
    def _parameters_go_together(self) -> Self:
        bound = {"eta": self.eta, "mu1": self.mu1, "mu2": self.mu2}
        given = [k for k, v in bound.items() if v is not None]
        if given and len(given) < 3:
            missing = ", ".join(k for k in bound if bound[k] is None)
            raise _FieldError(
                given[0],
                f"given without {missing} (eta, mu1 and mu2 go together)",
            )
        if self.alpha is None:
            if given:
                raise _FieldError("alpha", "required when eta, mu1 and mu2 are given")
            if self.b is not None:
                raise _FieldError("alpha", "required when b is given")
        return self


#: How a robot's gain is obtained, chosen by ``method``.
Design = Annotated[
    DecayDesign | InputBoundDesign | NoiseDesign | GainSpec, Field(discriminator="method")
]

# ---------------------------------------------------------------------------------------
# Robots
# ---------------------------------------------------------------------------------------


class Start(_Model):
    """Initial state of a robot.

    Attributes
    ----------
    x, y : float
        Position, m.
    theta : float
        Heading, rad (default 0).
    v : float
        Speed, m/s (default 0).
    """

    x: FiniteFloat
    y: FiniteFloat
    theta: FiniteFloat = 0.0
    v: FiniteFloat = 0.0


#: A controller reference: ``package.module:Class`` or ``path/to/file.py:Class``.
CONTROLLER_PATTERN = (
    r"^(?:[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*|[^:]+\.py):[A-Za-z_][A-Za-z0-9_]*$"
)


class Robot(_Model):
    """One ``[[robot]]`` table.

    The leader is the one robot without ``follows``; it tracks ``reference``. A follower
    keeps ``offset`` from the robot it follows.

    Attributes
    ----------
    id : str
        Unique id, ``^[A-Za-z0-9_-]{1,64}$`` (it is a Zenoh key segment).
    follows : str or None
        Id of the predecessor; ``None`` for the leader.
    start : Start
        Initial state.
    reference : Reference or None
        The leader's reference (required for the leader, forbidden for followers).
    offset : Offset or None
        Desired position minus the predecessor's (required for followers, forbidden for
        the leader).
    sigma : float
        Assumed bound σ on the predecessor's acceleration (>= 0, followers only;
        0 turns the robust term off).
    rho : float
        Width of the robust term's boundary layer (> 0).
    feedforward : bool
        Feed the offset's derivatives forward (theory.md §4; followers only).
    v_min : float
        Low-speed regularisation of the (u1, u2) → (a, ω) map, m/s (> 0).
    design : Design or None
        How the gain ``K`` is obtained (required by the paper's law, the default
        controller; a user's controller may use it or not).
    controller : str or None
        ``"package.module:Class"`` or ``"path/to/file.py:Class"`` of a user's controller
        (:mod:`platoon.agents.controller`); ``None`` runs the paper's law.
    params : dict
        The ``[robot.params]`` table, validated by the controller's own schema.
    """

    id: Annotated[str, Strict(), Field(pattern=ROBOT_ID_PATTERN)]
    follows: Annotated[str, Strict()] | None = None
    start: Start
    reference: Reference | None = None
    offset: Offset | None = None
    sigma: NonNegativeFloat = 0.0
    rho: PositiveFloat = DEFAULT_RHO
    feedforward: Annotated[bool, Strict()] = False
    v_min: PositiveFloat = DEFAULT_V_MIN
    design: Design | None = None
    controller: Annotated[str, Strict(), Field(pattern=CONTROLLER_PATTERN)] | None = None
    params: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _role_fields(self) -> Self:
        if self.controller is None:
            if self.design is None:
                raise _FieldError(
                    "design", "required: the paper's law (no 'controller') designs its gain"
                )
            if self.params:
                raise _FieldError("params", "only for a 'controller' (the paper's law has none)")
        if self.follows is None:
            if self.reference is None:
                raise _FieldError(
                    "reference",
                    "required: a robot without 'follows' is the leader and needs a reference",
                )
            if self.offset is not None:
                raise _FieldError("offset", "not allowed on the leader (it has no predecessor)")
            if self.sigma > 0.0:
                raise _FieldError(
                    "sigma", f"must be 0 on the leader (it has no predecessor), got {self.sigma!r}"
                )
            if self.feedforward:
                raise _FieldError("feedforward", "not allowed on the leader (it has no offset)")
        else:
            if self.offset is None:
                raise _FieldError("offset", "required for a follower")
            if self.reference is not None:
                raise _FieldError(
                    "reference", "not allowed on a follower (only the leader has one)"
                )
        return self

    def __hash__(self) -> int:
        """Hash the fields; of ``params`` (a dict) only its keys, consistently with ``==``.

        ``{"kp": 1} == {"kp": 1.0}``, so the values cannot be hashed as written.
        """
        fields = {**self.__dict__, "params": tuple(sorted(self.params))}
        return hash((type(self), *fields.values()))

    @property
    def is_leader(self) -> bool:
        """Whether this robot is the leader (it has no ``follows``)."""
        return self.follows is None

    @property
    def role(self) -> Literal["leader", "follower"]:
        """``"leader"`` or ``"follower"``."""
        return "leader" if self.follows is None else "follower"


# ---------------------------------------------------------------------------------------
# Scenario
# ---------------------------------------------------------------------------------------


def _robot_label(index: int, robot_id: object) -> str:
    """``robot[1] (f1)``, or ``robot[1]`` when the id is not a valid id."""
    if isinstance(robot_id, str) and re.fullmatch(ROBOT_ID_PATTERN, robot_id):
        return f"robot[{index}] ({robot_id})"
    return f"robot[{index}]"


class Scenario(_Model):
    """A whole scenario file.

    Build one with :func:`load_scenario` or :func:`parse_scenario`. Equality and hashing
    ignore :attr:`text` and :attr:`source`.

    Attributes
    ----------
    schema_version : int
        TOML key ``schema``; must equal ``SCENARIO_SCHEMA_VERSION``.
    name : str
        Non-empty name of the scenario.
    description : str
        Free text.
    sim : Sim
        Time step, duration, seed.
    limits : Limits
        Actuator limits (defaults from :mod:`platoon.protocol.constants`).
    sensors : Sensors
        Measurement noise (default: none).
    robots : tuple of Robot
        TOML ``[[robot]]``, in file order.
    faults : tuple of Fault
        TOML ``[[fault]]``: scheduled link and process faults (:mod:`platoon.protocol.faults`).
    requirements : tuple of Requirement
        TOML ``[[requirement]]``: what the task needs, monitored as STL formulas
        (:mod:`platoon.protocol.requirements`).
    """

    schema_version: Annotated[int, Strict()] = Field(alias="schema")
    name: Annotated[str, Strict()]
    description: Annotated[str, Strict()] = ""
    sim: Sim
    limits: Limits = Limits()
    sensors: Sensors = Sensors()
    robots: tuple[Robot, ...] = Field(alias="robot")
    faults: tuple[Fault, ...] = Field(default=(), alias="fault")
    requirements: tuple[Requirement, ...] = Field(default=(), alias="requirement")

    _text: str = ""
    _source: str = "<string>"

    @model_validator(mode="before")
    @classmethod
    def _toml_keys(cls, data: Any, info: ValidationInfo) -> Any:
        return _reject_python_names(
            data,
            info,
            {
                "schema_version": "schema",
                "robots": "robot",
                "faults": "fault",
                "requirements": "requirement",
            },
        )

    @field_validator("schema_version")
    @classmethod
    def _schema(cls, v: int) -> int:
        if v != SCENARIO_SCHEMA_VERSION:
            raise ValueError(
                f"unsupported schema version {v}, this code reads {SCENARIO_SCHEMA_VERSION}"
            )
        return v

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not v.strip():
            raise ValueError("must not be empty")
        return v

    @model_validator(mode="after")
    def _topology(self) -> Self:
        robots = self.robots
        if not robots:
            raise _FieldError("robot", "no robots (add at least one [[robot]] table)")
        labels = [_robot_label(i, r.id) for i, r in enumerate(robots)]
        first: dict[str, int] = {}
        for i, r in enumerate(robots):
            if r.id in first:
                raise _FieldError(
                    f"{labels[i]}.id", f"duplicate id '{r.id}' (also robot[{first[r.id]}])"
                )
            first[r.id] = i
        ids = ", ".join(r.id for r in robots)
        for i, r in enumerate(robots):
            if r.follows is None:
                continue
            if r.follows == r.id:
                raise _FieldError(f"{labels[i]}.follows", "a robot cannot follow itself")
            if r.follows not in first:
                raise _FieldError(
                    f"{labels[i]}.follows", f"'{r.follows}' names no robot (ids: {ids})"
                )
        leaders = [i for i, r in enumerate(robots) if r.follows is None]
        if len(leaders) > 1:
            names = ", ".join(robots[i].id for i in leaders)
            raise _FieldError(
                f"{labels[leaders[1]]}.follows",
                f"two leaders: {names} (every robot but the leader needs 'follows')",
            )
        follows = {r.id: r.follows for r in robots}
        for r in robots:
            path = [r.id]
            seen = {r.id}
            nxt = r.follows
            while nxt is not None:
                if nxt in seen:
                    loop = [*path[path.index(nxt) :], nxt]
                    what = f"cycle in follows: {' -> '.join(loop)}"
                    if not leaders:
                        raise _FieldError("robot", f"no leader (every robot has 'follows'); {what}")
                    raise _FieldError(f"{labels[first[loop[0]]]}.follows", what)
                seen.add(nxt)
                path.append(nxt)
                nxt = follows[nxt]
            # The walk ended at a robot without ``follows``: with one leader and no
            # cycle, every follower reaches the leader.
        for i, f in enumerate(self.faults):
            label = f"fault[{i}]"
            if f.robot == ALL_ROBOTS:
                if f.kind in PROCESS_KINDS:
                    raise _FieldError(
                        f"{label}.robot", f"a {f.kind} fault names one robot, not '*'"
                    )
            elif f.robot not in first:
                raise _FieldError(f"{label}.robot", f"'{f.robot}' names no robot (ids: {ids})")
            if f.start >= self.sim.duration:
                raise _FieldError(
                    f"{label}.start",
                    f"must be before the end of the run ({self.sim.duration!r} s), got {f.start!r}",
                )
        named: dict[str, int] = {}
        for i, f in enumerate(self.faults):
            if f.kind in PROCESS_KINDS:
                continue
            fname = scheduled_fault_name(f, i)
            if fname in named:
                raise _FieldError(
                    f"fault[{i}].name", f"duplicate name '{fname}' (also fault[{named[fname]}])"
                )
            named[fname] = i
        dt = self.sim.dt
        spans: dict[str, list[tuple[int, float, int]]] = {}
        for i, f in enumerate(self.faults):
            first, end = fault_span_ticks(f, dt)
            if end is not None and end <= first:
                raise _FieldError(
                    f"fault[{i}].end",
                    f"the window [{f.start!r}, {f.end!r}) s is shorter than one tick (dt = {dt!r})",
                )
            if f.kind == "freeze" and f.end > self.sim.duration:  # type: ignore[operator]
                raise _FieldError(
                    f"fault[{i}].end",
                    f"must be within the run ({self.sim.duration!r} s) so the agent is thawed, "
                    f"got {f.end!r}",
                )
            if f.kind in PROCESS_KINDS:
                stop: float = end if end is not None else math.inf  # freeze: its thaw tick
                if f.kind == "kill":
                    after = getattr(f, "restart_after", None)
                    stop = math.inf if after is None else first + tick_of(after, dt)
                spans.setdefault(f.robot, []).append((first, stop, i))
        # One process fault at a time per agent, counted in ticks: a frozen agent cannot be
        # killed, a killed one not frozen before its restart.
        for robot, items in spans.items():
            items.sort()
            for (_, stop, i), (start, _, j) in itertools.pairwise(items):
                if start < stop:
                    raise _FieldError(
                        f"fault[{max(i, j)}].start",
                        f"overlaps fault[{min(i, j)}] on agent {robot} (one process fault "
                        "at a time)",
                    )
        self._check_requirements(first, ids)
        return self

    def _check_requirements(self, first: dict[str, int], ids: str) -> None:
        """Every requirement names robots that exist, a window inside the run, a unique
        name; an ``stl`` formula names signals of robots that exist."""
        signal_robots = {r.id.replace("-", "_"): r.id for r in self.robots}
        names: dict[str, int] = {}
        for i, q in enumerate(self.requirements):
            label = f"requirement[{i}]"
            for rid in getattr(q, "robots", None) or ():
                if rid not in first:
                    raise _FieldError(f"{label}.robots", f"'{rid}' names no robot (ids: {ids})")
            try:
                q.check_window(self.sim.duration)
            except _FieldError as exc:
                raise _FieldError(f"{label}.{exc.path}", exc.message) from None
            if isinstance(q, StlRequirement):
                for sig, rid in q.signals():
                    if rid is not None and rid not in signal_robots:
                        raise _FieldError(
                            f"{label}.formula",
                            f"signal '{sig}' names no robot (ids: {ids}; write '-' as '_')",
                        )
            name = requirement_name(q, i, self.requirements)
            if name in names:
                raise _FieldError(
                    f"{label}.name", f"duplicate name '{name}' (also requirement[{names[name]}])"
                )
            names[name] = i

    def __eq__(self, other: object) -> bool:
        """Compare the schema fields, ignoring :attr:`text` and :attr:`source`."""
        if not isinstance(other, Scenario):
            return NotImplemented
        return type(self) is type(other) and self.__dict__ == other.__dict__

    def __hash__(self) -> int:
        """Hash the schema fields, consistently with ``==``."""
        return hash((type(self), *self.__dict__.values()))

    # -- convenience -----------------------------------------------------------------

    @property
    def text(self) -> str:
        """The raw TOML text this scenario was parsed from (``""`` if built in Python).

        :meth:`with_overrides` keeps it unchanged, so after an override it no longer
        describes the scenario exactly.
        """
        return self._text

    @property
    def source(self) -> str:
        """Where :attr:`text` came from: the file path, or the ``source`` given."""
        return self._source

    @property
    def leader(self) -> Robot:
        """The leader (the one robot without ``follows``)."""
        return next(r for r in self.robots if r.follows is None)

    @property
    def ticks(self) -> int:
        """Number of world steps of the run, ``round(duration / dt)`` (>= 1)."""
        return round(self.sim.duration / self.sim.dt)

    def robot(self, robot_id: str) -> Robot:
        """Return the robot with id ``robot_id``.

        Raises
        ------
        KeyError
            If no robot has that id.
        """
        for r in self.robots:
            if r.id == robot_id:
                return r
        raise KeyError(robot_id)

    def predecessor(self, robot_id: str) -> str | None:
        """Return the id of the robot that ``robot_id`` follows, ``None`` for the leader.

        Raises
        ------
        KeyError
            If no robot has that id.
        """
        return self.robot(robot_id).follows

    def chain_order(self) -> tuple[str, ...]:
        """Return the robot ids so that each comes after its predecessor.

        Among robots whose predecessor is already placed, file order decides, so a file
        that already lists predecessors first keeps its order.
        """
        placed: list[str] = []
        done: set[str] = set()
        pending = list(self.robots)
        while pending:
            for j, r in enumerate(pending):
                if r.follows is None or r.follows in done:
                    placed.append(r.id)
                    done.add(r.id)
                    del pending[j]
                    break
        return tuple(placed)

    def with_overrides(self, seed: int | None = None, noise_free: bool = False) -> Scenario:
        """Return a copy with the seed replaced and/or every noise turned off.

        Parameters
        ----------
        seed : int or None
            New ``sim.seed`` (>= 0); ``None`` keeps the file's.
        noise_free : bool
            If true, every ``[sensors]`` entry becomes ``{ dist = "none" }``.

        Returns
        -------
        Scenario
            The copy; :attr:`text` and :attr:`source` are those of ``self``.

        Raises
        ------
        ScenarioError
            If ``seed`` is not an integer >= 0.
        """
        update: dict[str, Any] = {}
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
                raise ScenarioError(
                    f"{self.source}: sim.seed: must be an integer >= 0, got {seed!r}"
                )
            update["sim"] = self.sim.model_copy(update={"seed": seed})
        if noise_free:
            update["sensors"] = Sensors()
        return self.model_copy(update=update)


# ---------------------------------------------------------------------------------------
# Loading and error messages
# ---------------------------------------------------------------------------------------

_UNION_FIELDS = frozenset(
    {"position", "velocity", "heading", "speed", "reference", "offset", "design"}
)
_UNION_TAGS = frozenset(
    {
        "none",
        "uniform",
        "normal",
        "circle",
        "ramp",
        "lemniscate",
        "waypoints",
        "constant",
        "exponential",
        "decay",
        "input-bound",
        "noise",
        "gain",
    }
)


_FAULT_TAGS = frozenset(LINK_KINDS + PROCESS_KINDS)


@functools.cache
def _known_keys() -> tuple[str, ...]:
    """Every TOML key of the schema, to suggest a fix for a misspelt one."""
    keys: set[str] = set()
    pending: list[type[BaseModel]] = [Scenario]
    seen: set[type[BaseModel]] = set()
    while pending:
        model = pending.pop()
        if model in seen:
            continue
        seen.add(model)
        for name, info in model.model_fields.items():
            keys.add(info.alias or name)
            pending.extend(t for t in _models_in(info.annotation) if t not in seen)
    return tuple(sorted(keys))


def _models_in(annotation: Any) -> list[type[BaseModel]]:
    """The model classes mentioned anywhere in a type annotation."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    found: list[type[BaseModel]] = []
    for arg in get_args(annotation):
        found.extend(_models_in(arg))
    return found


def _toml_type(value: object) -> str:
    """Name of a parsed TOML value's type, as the TOML spec calls it."""
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "string"
    if isinstance(value, Mapping):
        return "table"
    if isinstance(value, list | tuple):
        return "array"
    return "date/time"


def _show(value: object) -> str:
    """Short one-line rendering of an input value."""
    text = repr(value)
    text = text.replace("\n", " ")
    return text if len(text) <= 60 else text[:57] + "..."


def _format_loc(loc: tuple[int | str, ...], data: object) -> str:
    """Render a pydantic location as a field path, dropping union tags."""
    parts: list[str] = []
    prev: int | str | None = None
    node: object = data
    for item in loc:
        # A design or fault validated on its own (parse_design) starts with its tag.
        top = prev is None and not parts
        if isinstance(item, str) and item in _UNION_TAGS and (prev in _UNION_FIELDS or top):
            prev = item
            continue  # the tag of a discriminated union, not a key of the file
        in_fault = prev is None or (isinstance(prev, int) and parts[:1] == [f"fault[{prev}]"])
        if isinstance(item, str) and item in _FAULT_TAGS and in_fault:
            prev = item
            continue  # the kind of a [[fault]] entry (or of a live fault)
        if isinstance(item, int):
            if parts == ["robot"] and isinstance(node, list) and 0 <= item < len(node):
                robot = node[item]
                rid = robot.get("id") if isinstance(robot, Mapping) else None
                parts[-1] = _robot_label(item, rid)
            else:
                parts[-1] = f"{parts[-1]}[{item}]" if parts else f"[{item}]"
            node = node[item] if isinstance(node, list) and 0 <= item < len(node) else None
        else:
            parts.append(item)
            node = node.get(item) if isinstance(node, Mapping) else None
        prev = item
    return ".".join(parts)


def _describe(err: Mapping[str, Any]) -> tuple[str, str]:
    """Return ``(extra path, message)`` for one pydantic error."""
    kind = err["type"]
    ctx = err.get("ctx") or {}
    value = err.get("input")
    got = f"got {_toml_type(value)} {_show(value)}"
    if kind == "value_error":
        exc = ctx.get("error")
        if isinstance(exc, _FieldError):
            return exc.path, exc.message
        return "", str(exc)
    if kind == "extra_forbidden":
        key = err["loc"][-1] if err["loc"] else ""
        close = difflib.get_close_matches(str(key), _known_keys(), n=1, cutoff=0.75)
        if close and close[0] == key:
            return "", "not a key of this table (it belongs to another kind or table)"
        return "", f"unknown key (did you mean '{close[0]}'?)" if close else "unknown key"
    if kind == "missing":
        return "", "required field missing"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<"}.get(kind, "<=")
        limit = next(iter(ctx.values()))
        shown = f"{limit:g}" if isinstance(limit, int | float) else str(limit)
        return "", f"must be {op} {shown}, got {_show(value)}"
    if kind == "finite_number":
        return "", f"must be a finite number, got {_show(value)}"
    if kind in ("float_type", "float_parsing"):
        return "", f"must be a number, {got}"
    if kind in ("int_type", "int_parsing", "int_from_float"):
        return "", f"must be an integer, {got}"
    if kind in ("string_type",):
        return "", f"must be a string, {got}"
    if kind in ("bool_type", "bool_parsing"):
        return "", f"must be true or false, {got}"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return "", f"must be a table, {got}"
    if kind in ("tuple_type", "list_type"):
        return "", f"must be an array, {got}"
    if kind in ("too_short", "too_long"):
        n = ctx.get("actual_length")
        lo = ctx.get("min_length")
        hi = ctx.get("max_length")
        if lo is not None and hi is not None and lo == hi:
            want = f"exactly {lo}"
        elif kind == "too_short":
            want = f"at least {lo}"
        else:
            want = f"at most {hi}"
        return "", f"must have {want} items, got {n}"
    if kind == "string_pattern_mismatch":
        return (
            "",
            f"must match {ctx.get('pattern')} (letters, digits, '_', '-'), got {_show(value)}",
        )
    if kind == "string_too_short":
        return "", "must not be empty"
    if kind == "union_tag_invalid":
        return "", (
            f"{ctx.get('discriminator')} must be one of {ctx.get('expected_tags')}, "
            f"got {_show(ctx.get('tag'))}"
        )
    if kind == "union_tag_not_found":
        return "", f"missing the key {ctx.get('discriminator')}"
    if kind == "literal_error":
        return "", f"must be {ctx.get('expected')}, got {_show(value)}"
    return "", str(err.get("msg", kind)).replace("\n", " ")


def describe_validation_error(source: str, exc: ValidationError, data: object) -> str:
    """Turn a pydantic ``ValidationError`` into the one-line ``ScenarioError`` message."""
    errors = exc.errors(include_url=False)
    # A misspelt key shows up as an unknown key plus, often, a missing one: the unknown
    # key is the cause, so report it first.
    errors.sort(key=lambda e: e["type"] != "extra_forbidden")
    first = errors[0]
    path = _format_loc(tuple(first["loc"]), data)
    extra, message = _describe(first)
    if extra:
        path = f"{path}.{extra}" if path else extra
    line = f"{source}: {path}: {message}" if path else f"{source}: {message}"
    more = len(errors) - 1
    if more:
        line += f" (and {more} more error{'s' if more > 1 else ''})"
    return line.replace("\n", " ")


_FAULT_ADAPTER: TypeAdapter[Any] = TypeAdapter(Fault)


def parse_fault(data: dict[str, Any], source: str = "fault") -> LinkFault | ProcessFault:
    """Validate one fault given as a mapping (a live fault, or a test's).

    As in a ``[[fault]]`` table, a time may be ``"30ms"`` and a probability ``"2%"``
    (:mod:`platoon.protocol.faults`, ``parse_duration`` and ``parse_probability``), and
    ``kind = "loss"`` is netem's name of ``drop``.

    Raises
    ------
    ScenarioError
        One line naming the field and what is wrong.
    """
    fault: LinkFault | ProcessFault = _validated(_FAULT_ADAPTER, data, source)
    return fault


_DESIGN_ADAPTER: TypeAdapter[Any] = TypeAdapter(Design)


def parse_design(data: dict[str, Any], source: str = "design") -> Design:
    """Validate one design spec given as a mapping, as a robot's ``design`` table is.

    Raises
    ------
    ScenarioError
        One line naming the field and what is wrong.
    """
    design: Design = _validated(_DESIGN_ADAPTER, data, source)
    return design


def _validated(adapter: TypeAdapter[Any], data: dict[str, Any], source: str) -> Any:
    """``data`` validated by ``adapter``, or the one-line ``ScenarioError`` naming the field."""
    try:
        return adapter.validate_python(data)
    except ValidationError as exc:
        raise ScenarioError(describe_validation_error(source, exc, data)) from None


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """Parse and validate a scenario from TOML text.

    Parameters
    ----------
    text : str
        The TOML document.
    source : str
        Name of where it came from (a path), used in error messages and kept as
        :attr:`Scenario.source`.

    Returns
    -------
    Scenario
        The validated scenario, with :attr:`Scenario.text` set to ``text``.

    Raises
    ------
    ScenarioError
        If the text is not valid TOML or does not satisfy the schema. The message is
        one line, ``<source>: <field path>: <what is wrong>``.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: TOML syntax error: {exc}".replace("\n", " ")) from None
    try:
        scenario = Scenario.model_validate(data, context={_CONTEXT_TOML: True})
    except ValidationError as exc:
        raise ScenarioError(describe_validation_error(source, exc, data)) from None
    scenario._text = text
    scenario._source = source
    return scenario


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read, parse and validate a scenario file.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.toml`` file (UTF-8).

    Returns
    -------
    Scenario
        The validated scenario; :attr:`Scenario.source` is ``str(path)``.

    Raises
    ------
    ScenarioError
        If the file cannot be read, is not UTF-8 or TOML, or is invalid.
    """
    source = os.fspath(path)
    try:
        with open(source, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ScenarioError(f"{source}: cannot read scenario file: {reason}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{source}: not UTF-8 text (byte {exc.start})") from None
    return parse_scenario(text, source)


def scenario_with_overrides(
    path: str | os.PathLike[str], seed: int | None, noise_free: bool
) -> Scenario:
    """:func:`load_scenario`, then ``--seed`` and ``--noise-free`` (see
    :meth:`Scenario.with_overrides`)."""
    scenario = load_scenario(path)
    if seed is not None or noise_free:
        scenario = scenario.with_overrides(seed=seed, noise_free=noise_free)
    return scenario
