"""The controller interface: what a user implements to run their own law (docs/controllers.md).

A controller is a class that subclasses :class:`ControllerBase`. An agent makes one per
robot at start-up from the robot's own scenario entry (the controllers are fully
decentralised), then calls it once per tick:

1. ``__init__(context, params)``: ``context`` is the robot's :class:`RobotContext`,
   ``params`` its ``[robot.params]`` table validated by the class's own ``Params`` schema
   (a pydantic model; unknown keys are errors).
2. :meth:`ControllerBase.design`, once: may solve an LMI; returns the gain ``K``, the
   Lyapunov matrix ``P`` and the certificate the agent publishes on ``agent/<robot>/gains``.
   The verdict checks what the certificate claims (docs/verdicts.md); a controller that
   claims nothing returns :func:`uncertified` and its robot's verdict is NOT VERIFIED.
3. :meth:`ControllerBase.step`, every tick: from the robot's :class:`Measurement` to a
   :class:`Command` with ``(a, ω)`` and the reported Cartesian ``u`` and ``u_fb``.

A follower's controller that sets :attr:`ControllerBase.uses_predecessor_command` is also
handed its predecessor's command of the same tick, through
:meth:`ControllerBase.predecessor_command`, before its ``step`` (vehicle-to-vehicle: the
agent reads the predecessor's ``cmd`` key, docs/protocol.md).

A scenario selects a controller per robot with ``controller = "package.module:Class"`` (or
``"path/to/file.py:Class"``, relative to the scenario file), and ``platoon agent
--controller`` overrides it. :func:`load_controller` resolves the reference; every problem
with it is a :class:`ControllerError` whose one line names the robot and what is wrong.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from platoon.protocol.errors import PlatoonError
from platoon.protocol.messages import Command, Measurement
from platoon.protocol.scenario import Robot, Scenario

__all__ = [
    "ControllerBase",
    "ControllerError",
    "ControllerStepError",
    "NoParams",
    "RobotContext",
    "check_controllers",
    "check_design",
    "guarded",
    "guarded_lead",
    "load_controller",
    "make_controller",
    "uncertified",
]


class ControllerError(PlatoonError, ValueError):
    """A controller reference or its parameters are wrong (exit status 2)."""


class ControllerStepError(PlatoonError, RuntimeError):
    """A controller's ``step()`` raised during the run (exit status 4)."""


def guarded(controller: ControllerBase) -> Callable[[Measurement], Command]:
    """``controller.step``, with an exception from it turned into a :class:`ControllerStepError`.

    For a user's controller: its failure is one line naming the robot and the tick, not a
    traceback. The built-in's ``step`` is called bare (a bug there should show its
    traceback, and the wrapper costs a call per robot and tick).
    """
    step = controller.step

    def guarded_step(meas: Measurement) -> Command:
        try:
            return step(meas)
        except Exception as exc:
            raise _raised(meas.robot, "step", exc, meas.k) from exc

    return guarded_step


def guarded_lead(controller: ControllerBase, robot_id: str) -> Callable[[Command], None]:
    """``controller.predecessor_command``, guarded as :func:`guarded` guards ``step``."""
    hook = controller.predecessor_command

    def guarded_hook(cmd: Command) -> None:
        try:
            hook(cmd)
        except Exception as exc:
            raise _raised(robot_id, "predecessor_command", exc, cmd.k) from exc

    return guarded_hook


def _raised(robot: str, method: str, exc: Exception, k: int) -> ControllerStepError:
    return ControllerStepError(
        f"robot {robot}: its controller's {method}() raised {exc!r} at tick {k}"
    )


class NoParams(BaseModel):
    """The schema of a controller that takes no parameters."""

    model_config = ConfigDict(extra="forbid", frozen=True)


@dataclass(frozen=True)
class RobotContext:
    """What a controller may know at start-up: its own robot's entry and the sensor model.

    Attributes
    ----------
    scenario : Scenario
        The whole scenario (a decentralised controller reads only its own robot's entry,
        the sensors and ``sim.dt``; nothing enforces that).
    robot : Robot
        This robot's ``[[robot]]`` entry.
    """

    scenario: Scenario
    robot: Robot

    @property
    def dt(self) -> float:
        """Tick length, s: the measurement of tick ``k`` is taken at ``t = k·dt``."""
        return self.scenario.sim.dt

    @property
    def delta_e(self) -> float:
        """``Δe = max ‖δ‖²`` of the sensors' noise on the error (0 when noise-free)."""
        return self.scenario.sensors.delta_e()


class ControllerBase(ABC):
    """Base class of every controller, built-in or a user's.

    Subclasses set ``Params`` to a pydantic model of their ``[robot.params]`` table and
    implement :meth:`design` and :meth:`step`.

    Parameters
    ----------
    context : RobotContext
        The robot this controller drives.
    params : pydantic.BaseModel
        Its validated ``[robot.params]``.
    """

    #: Schema of the ``[robot.params]`` table.
    Params: ClassVar[type[BaseModel]] = NoParams

    #: A follower's controller that sets this is handed its predecessor's command of each
    #: tick (:meth:`predecessor_command`) before its :meth:`step` for that tick. The agent
    #: then waits for that command (docs/controllers.md, "Vehicle-to-vehicle").
    uses_predecessor_command: ClassVar[bool] = False

    #: True for a controller whose ``step`` and hooks keep no state between ticks: one
    #: instance can then serve a restarted agent, or every run of a sweep. Any other is
    #: made afresh, as a new agent process makes it.
    stateless: ClassVar[bool] = False

    #: The built-in law this controller runs (``"paper"``, ``"string-stable"``:
    #: :data:`platoon.protocol.constants.BUILTIN_LAWS`), or ``None`` for its own. A subclass
    #: inherits its parent's declaration unless it declares another. The agent publishes it
    #: in its gains message, and the verdict computes every command of a built-in law again
    #: from what it answered (docs/verdicts.md, "Law conformance"); a controller that
    #: declares a law and does not run it is FAILED.
    declared_law: ClassVar[str | None] = None

    def __init__(self, context: RobotContext, params: BaseModel) -> None:
        self.context = context
        self.params = params

    @abstractmethod
    def design(self) -> Any:
        """Solve the gains once at start-up.

        Returns
        -------
        platoon.agents.lmi.GainResult
            ``method``, ``K`` (2×4), ``P`` (4×4) and the certificate that the agent
            publishes; :func:`uncertified` for a controller that claims no guarantee.
        """

    @abstractmethod
    def step(self, meas: Measurement) -> Command:
        """The command answering ``meas`` (same ``k`` and robot)."""

    def predecessor_command(self, cmd: Command) -> None:  # noqa: B027 (optional hook)
        """Take the predecessor's newest command, before :meth:`step` answers this tick.

        Called only when :attr:`uses_predecessor_command` is set and the robot follows
        another. ``cmd.k`` is the tick the predecessor answered: the same as the
        measurement about to be answered, or older when the predecessor has not answered
        this tick (it was lost, frozen, or missed a measurement).
        """


def uncertified(method: str, K: Any = None, P: Any = None, message: str = "") -> Any:
    """A design result that claims no guarantee (the verdict: NOT VERIFIED).

    Parameters
    ----------
    method : str
        Name of the design, as published (at most 32 characters).
    K, P : array_like, optional
        The gain and a Lyapunov matrix, if the controller has them (zeros otherwise: the
        wire carries finite numbers only, and the verdict reads neither without a
        certificate).
    message : str
        Why there is no certificate.
    """
    from platoon.agents.lmi import Certificate, GainResult

    k = np.zeros((2, 4)) if K is None else np.asarray(K, dtype=np.float64)
    p = np.zeros((4, 4)) if P is None else np.asarray(P, dtype=np.float64)
    cert = Certificate(
        certified=False,
        closed_loop_eigenvalues=(),
        spectral_abscissa=float("nan"),
        decay_rate=None,
        alpha=None,
        lmi_margins={},
        eta=None,
        mu1=None,
        mu2=None,
        b=None,
        kappa=None,
        noise_bound=None,
        p_source="none",
        solver_status=None,
        solve_time_s=0.0,
        message=message or f"{method}: no certificate claimed",
    )
    return GainResult(method=method, K=k, P=p, certificate=cert)


def _import(module: str, base_dir: Path | None) -> Any:
    if module.endswith(".py"):
        path = Path(module)
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        if not path.is_file():
            raise ControllerError(f"no such file {str(path)!r}")
        # One module per file and process, as for an imported package (loaded once).
        name = f"platoon_user_controller_{abs(hash(str(path.resolve())))}"
        if name in sys.modules:
            return sys.modules[name]
        spec = importlib.util.spec_from_file_location(name, path)
        if spec is None or spec.loader is None:
            raise ControllerError(f"cannot load {str(path)!r} as a Python module")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        try:
            spec.loader.exec_module(mod)
        except Exception as exc:  # the user's module failed: say how, in one line
            del sys.modules[name]
            raise ControllerError(f"importing {str(path)!r} failed: {exc!r}") from exc
        return mod
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        raise ControllerError(f"no module named {exc.name!r}") from exc
    except Exception as exc:  # the user's module failed: say how, in one line
        raise ControllerError(f"importing {module!r} failed: {exc!r}") from exc


def load_controller(reference: str, base_dir: Path | None = None) -> type[ControllerBase]:
    """The class a ``"module:Class"`` or ``"file.py:Class"`` reference names.

    Raises
    ------
    ControllerError
        The module or file is missing or fails to import, it has no such class, or the
        class is not a :class:`ControllerBase`.
    """
    module, sep, name = reference.rpartition(":")
    if not sep or not module or not name:
        raise ControllerError(f"{reference!r} is not 'package.module:Class' or 'file.py:Class'")
    mod = _import(module, base_dir)
    cls = getattr(mod, name, None)
    if cls is None:
        raise ControllerError(f"{module!r} has no {name!r}")
    if not (inspect.isclass(cls) and issubclass(cls, ControllerBase)):
        raise ControllerError(
            f"{reference!r} is not a subclass of {ControllerBase.__module__}.ControllerBase"
        )
    if inspect.isabstract(cls):
        raise ControllerError(f"{reference!r} does not implement design() and step()")
    return cls


def make_controller(
    scenario: Scenario, robot_id: str, reference: str | None = None, *, validate_only: bool = False
) -> ControllerBase | None:
    """Instantiate robot ``robot_id``'s controller with its validated parameters.

    Parameters
    ----------
    scenario : Scenario
        The validated scenario.
    robot_id : str
        Which robot.
    reference : str, optional
        Overrides the robot's ``controller`` (``platoon agent --controller``); a file
        path in it is relative to the working directory, one in the scenario to the
        scenario file (to the working directory for a scenario fetched from the world).
    validate_only : bool
        Resolve the class and validate the parameters, and return ``None`` without
        instantiating it (``platoon run``'s check before it starts anything).

    Raises
    ------
    ControllerError
        A bad reference or bad parameters; the message names the robot.
    """
    robot = scenario.robot(robot_id)
    ref = reference or robot.controller or "platoon.agents.builtin:Paper"
    # A file in the scenario is relative to the scenario file; an override, to the cwd.
    source = Path(scenario.source) if scenario.source else None
    base_dir = source.parent if source is not None and source.is_file() else None
    if reference is not None:
        base_dir = Path.cwd()
    try:
        cls = load_controller(ref, base_dir)
        try:
            params = cls.Params.model_validate(robot.params)
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(x) for x in first["loc"]) or "params"
            raise ControllerError(f"params.{where}: {first['msg']}") from None
        if validate_only:
            return None
        try:
            return cls(RobotContext(scenario, robot), params)
        except Exception as exc:  # the user's __init__ failed: one line, exit 2
            raise ControllerError(f"__init__ raised {exc!r}") from exc
    except ControllerError as exc:
        raise ControllerError(f"robot {robot_id}: controller {ref!r}: {exc}") from None


def check_design(robot_id: str, reference: str, design: Any) -> None:
    """Reject a design step's result that an agent could not publish.

    Raises
    ------
    ControllerError
        ``K`` is not a finite 2×4 array, ``P`` not a finite 4×4 one, or the method name is
        not a short string (the gains message carries these, docs/protocol.md).
    """
    where = f"robot {robot_id}: controller {reference!r}: design() returned"
    method = getattr(design, "method", None)
    if not isinstance(method, str) or not 0 < len(method) <= 32:
        raise ControllerError(f"{where} no method name of 1 to 32 characters: {method!r}")
    for name, shape in (("K", (2, 4)), ("P", (4, 4))):
        m = np.asarray(getattr(design, name, None), dtype=np.float64)
        if m.shape != shape or not np.all(np.isfinite(m)):
            raise ControllerError(
                f"{where} a {name} that is not a finite {shape[0]}x{shape[1]} array"
            )


def check_controllers(scenario: Scenario, skip: frozenset[str] = frozenset()) -> None:
    """Resolve every user's controller of ``scenario`` and validate its parameters.

    ``platoon run`` calls it before anything starts, so a bad reference is one line and
    exit 2, not a failed agent. The paper's law (no ``controller``) needs no check, nor do
    the robots in ``skip`` (run by a foreign agent, ``--agent-command``). No controller is
    instantiated: ``__init__`` and ``design()`` run in the agent only.

    Raises
    ------
    ControllerError
        The first robot whose controller reference or parameters are wrong.
    """
    for robot in scenario.robots:
        if robot.controller is not None and robot.id not in skip:
            make_controller(scenario, robot.id, validate_only=True)
