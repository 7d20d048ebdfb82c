"""Numbers that every process must agree on, defined once.

Controllers take every number from the scenario; the defaults a scenario falls
back to live here and nowhere else.
"""

from __future__ import annotations

from typing import Final

#: Default world-enforced actuator limits (scenario ``[limits]``).
DEFAULT_ACCEL_LIMIT: Final[float] = 2.0  # |a| max, m/s^2
DEFAULT_OMEGA_LIMIT: Final[float] = 3.0  # |omega| max, rad/s
DEFAULT_SPEED_LIMIT: Final[float] = 2.0  # |v| max, m/s

#: Default low-speed regularisation of the (u1, u2) -> (a, omega) map (theory.md §2):
#: omega divides by sign(v) * max(|v|, v_min).
DEFAULT_V_MIN: Final[float] = 0.01  # m/s

#: Default width of the follower's continuous boundary layer (Remark 1, theory.md §4).
DEFAULT_RHO: Final[float] = 1e-3

#: Margin used to make the strict LMIs non-strict: ``X < 0`` is solved as
#: ``X <= -LMI_MARGIN * I``. The paper's epsilon_0 is 2e-9; that is below Clarabel's
#: tolerances, so we use a margin the solver can resolve and verify it independently.
DEFAULT_LMI_MARGIN: Final[float] = 1e-7

#: An LMI counts as satisfied by the independent numpy check when its margin
#: (the smallest eigenvalue of the matrix that must be positive definite) exceeds
#: this; solver round-off makes exact zero meaningless.
LMI_CHECK_TOLERANCE: Final[float] = 1e-9

#: Fraction of a run, at its end, over which "steady state" metrics are taken.
STEADY_STATE_FRACTION: Final[float] = 0.10

#: Normal noise is unbounded; the steady-state bound uses this many standard deviations
#: as its "max |delta|". Documented in docs/theory-notes (the bound is then not a hard
#: guarantee for normal noise).
NORMAL_NOISE_SIGMAS: Final[float] = 3.0

#: Scenario schema version this code reads.
SCENARIO_SCHEMA_VERSION: Final[int] = 1

#: Runtime defaults of the world process (``platoon world`` / ``platoon run``).
DEFAULT_DEADLINE_S: Final[float] = 5.0  # lockstep: wall seconds to wait for a tick's commands
DEFAULT_STARTUP_TIMEOUT_S: Final[float] = 60.0  # wall seconds to wait for every agent
DEFAULT_FETCH_TIMEOUT_S: Final[float] = 30.0  # wall seconds an agent waits for its world
#: Wall seconds between scenario queries that came back empty at once (no world yet).
FETCH_RETRY_S: Final[float] = 0.05
DEFAULT_HOLD_S: Final[float] = 0.5  # sim seconds to hold a lost robot's last command
DEFAULT_POLICY: Final[str] = "hold-brake"
#: What a robot without a fresh command gets (``hold-brake`` holds, then brakes to a stop;
#: ``abort`` ends the run as failed): see :mod:`platoon.world.actuator`.
POLICIES: Final[tuple[str, ...]] = ("hold-brake", "abort")
#: The world's clocks: ``lockstep`` waits for every command, ``realtime`` ticks every dt.
CLOCKS: Final[tuple[str, ...]] = ("lockstep", "realtime")

#: Longest time a fault field (start, end, delay, jitter, lag, restart_after) may give, s:
#: about a year of sim time, far beyond any run, and small enough to count in ticks.
MAX_FAULT_TIME_S: Final[float] = 3.2e7
#: Longest name of a fault (``[[fault]]`` ``name``, ``platoon fault --name``), in characters:
#: room for a generated ``<kind>-<link>-<robot>-<n>`` with a robot id of 64.
FAULT_NAME_CHARS: Final[int] = 128

#: The project's distribution name on the package index (the import name is ``platoon``;
#: the index's ``platoon`` is another project). Versions are looked up under this name.
DISTRIBUTION: Final[str] = "wmr-platoon"

#: The built-in control laws a controller may declare that it runs (the gains message's
#: ``law``, docs/protocol.md): the paper's laws (9) and (22), and the string-stable law
#: (22) with the predecessor's command fed forward (theory-notes §14). The verdict computes
#: every command of a robot that declares one of them again (docs/verdicts.md).
LAW_PAPER: Final[str] = "paper"
LAW_STRING_STABLE: Final[str] = "string-stable"
BUILTIN_LAWS: Final[tuple[str, ...]] = (LAW_PAPER, LAW_STRING_STABLE)
