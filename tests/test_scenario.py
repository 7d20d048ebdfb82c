"""Tests of the scenario schema: shipped files load, bad files give one clear line."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pydantic
import pytest

from platoon.agents.offsets import make_offset
from platoon.agents.references import make_reference
from platoon.protocol.constants import (
    DEFAULT_ACCEL_LIMIT,
    DEFAULT_LMI_MARGIN,
    DEFAULT_RHO,
    DEFAULT_V_MIN,
    NORMAL_NOISE_SIGMAS,
)
from platoon.protocol.errors import PlatoonError, ScenarioError
from platoon.protocol.scenario import (
    CircleRef,
    ConstantOffset,
    ExponentialOffset,
    GainSpec,
    NoNoise,
    NormalNoise,
    Scenario,
    Sensors,
    UniformNoise,
    load_scenario,
    parse_scenario,
)

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
SHIPPED = sorted(SCENARIO_DIR.glob("*.toml"))

# A small valid scenario that the error tests break one way at a time. No comments, so
# a replacement can only hit the line it means.
BASE = """\
schema = 1
name = "base"

[sim]
dt = 0.01
duration = 1.0
seed = 3

[sensors]
position = { dist = "uniform", low = 0.0, high = 2e-5 }
velocity = { dist = "normal", std = 1e-3 }

[[robot]]
id = "leader"
start = { x = 0.0, y = 0.0, theta = 0.5 }
reference = { kind = "circle", center = [0.0, 0.0], radius = 2.0, omega = 0.025 }
design = { method = "input-bound", alpha = 0.04, eta = 0.04, mu1 = 4.0, mu2 = 0.3 }

[[robot]]
id = "f1"
follows = "leader"
start = { x = -1.0, y = 0.0 }
offset = { kind = "exponential", from = [-1.0, 0.0], to = [-0.5, 0.0], rate = 1.0 }
sigma = 0.05
design = { method = "gain", K = [[-1.0, 0.0, -1.0, 0.0], [0.0, -1.0, 0.0, -1.0]] }

[[robot]]
id = "f2"
follows = "f1"
start = { x = -2.0, y = 0.0 }
offset = { kind = "constant", value = [-1.0, 0.0] }
design = { method = "noise", alpha = 0.04, b = 1.55 }
"""

GAIN = 'design = { method = "gain", K = [[-1.0, 0.0, -1.0, 0.0], [0.0, -1.0, 0.0, -1.0]] }'


def _edit(*replacements: tuple[str, str]) -> str:
    """Return BASE with each ``(old, new)`` applied; ``old`` must occur exactly once."""
    text = BASE
    for old, new in replacements:
        assert text.count(old) == 1, f"test bug: {old!r} occurs {text.count(old)} times"
        text = text.replace(old, new)
    return text


def _error_of(tmp_path: Path, text: str) -> tuple[str, str]:
    """Write ``text`` to a file, load it, and return ``(file name, error message)``."""
    path = tmp_path / "bad-scenario.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    return str(path), str(info.value)


# ---------------------------------------------------------------------------------------
# Shipped scenarios
# ---------------------------------------------------------------------------------------


def test_the_expected_files_are_shipped() -> None:
    names = {p.name for p in SHIPPED}
    assert names >= {
        "paper-4.1-single-printed.toml",
        "paper-4.1-single-designed.toml",
        "paper-5.1-formation-case1-printed.toml",
        "paper-5.1-formation-case1-designed.toml",
        "paper-5.2-formation-case2-printed.toml",
        "paper-5.2-formation-case2-designed.toml",
        "chain-10-lemniscate.toml",
    }


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_scenario_loads(path: Path) -> None:
    scn = load_scenario(path)
    assert scn.source == str(path)
    assert scn.text == path.read_text(encoding="utf-8")
    assert scn.sim.dt == 0.01
    assert scn.ticks >= 1
    assert scn.leader.reference is not None
    assert set(scn.chain_order()) == {r.id for r in scn.robots}
    # The paper's noise: U(0, 2e-5) on position and U(0, 1e-3) on velocity components.
    assert scn.sensors.position == UniformNoise(dist="uniform", low=0.0, high=2e-5)
    assert scn.sensors.velocity == UniformNoise(dist="uniform", low=0.0, high=1e-3)
    # The file documents its choices in a comment at the top.
    assert scn.text.startswith("#")


def test_shipped_scenario_names_are_distinct() -> None:
    names = [load_scenario(p).name for p in SHIPPED]
    assert len(set(names)) == len(names)
    assert "paper-formation-case2" in names


def _initial_direction(scn: Scenario) -> float:
    """Direction of the leader's reference velocity at t = 0, as the agents evaluate it."""
    _, (vx, vy), _ = make_reference(scn.leader.reference).sample(0.0)
    return math.atan2(vy, vx)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_start_headings_follow_the_reference(path: Path) -> None:
    scn = load_scenario(path)
    heading = _initial_direction(scn)
    for robot in scn.robots:
        assert math.isclose(robot.start.theta, heading, abs_tol=1e-9), robot.id


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_specs_build_in_the_agents(path: Path) -> None:
    """The agents' factories accept the validated specs (the schema is their input)."""
    scn = load_scenario(path)
    samples = [make_reference(scn.leader.reference).sample(t) for t in (0.0, scn.sim.duration)]
    samples += [
        make_offset(robot.offset).sample(t)
        for robot in scn.robots
        if not robot.is_leader
        for t in (0.0, scn.sim.duration)
    ]
    values = [x for sample in samples for vec in sample for x in vec]
    assert values and all(math.isfinite(x) for x in values)


@pytest.mark.parametrize(
    "name", ["paper-5.2-formation-case2-printed.toml", "chain-10-lemniscate.toml"]
)
def test_starts_sit_on_the_initial_offsets(name: str) -> None:
    scn = load_scenario(SCENARIO_DIR / name)
    for robot in scn.robots:
        if robot.is_leader:
            continue
        pred = scn.robot(robot.follows)
        offset = robot.offset
        d0 = offset.value if isinstance(offset, ConstantOffset) else offset.from_
        rel = (robot.start.x - pred.start.x, robot.start.y - pred.start.y)
        assert rel == pytest.approx(d0, abs=2e-6), robot.id


@pytest.mark.parametrize("variant", ["printed", "designed"])
def test_case2_triangles_have_sides_2_then_1(variant: str) -> None:
    scn = load_scenario(SCENARIO_DIR / f"paper-5.2-formation-case2-{variant}.toml")
    f1, f2 = scn.robot("f1").offset, scn.robot("f2").offset
    assert isinstance(f1, ExponentialOffset) and isinstance(f2, ExponentialOffset)
    for attr, side in (("from_", 2.0), ("to", 1.0)):
        l_f1 = getattr(f1, attr)  # f1 - leader
        f2_f1 = getattr(f2, attr)  # f2 - f1
        l_f2 = (l_f1[0] + f2_f1[0], l_f1[1] + f2_f1[1])
        for vec in (l_f1, f2_f1, l_f2):
            assert math.hypot(*vec) == pytest.approx(side, abs=1e-5)
    # It points along the direction of travel: the leader leads, 45 deg.
    centroid = ((2 * f1.from_[0] + f2.from_[0]) / 3, (2 * f1.from_[1] + f2.from_[1]) / 3)
    assert math.atan2(-centroid[1], -centroid[0]) == pytest.approx(math.pi / 4, abs=1e-5)


def test_paper_printed_gains_are_pinned() -> None:
    s41 = load_scenario(SCENARIO_DIR / "paper-4.1-single-printed.toml")
    design = s41.leader.design
    assert isinstance(design, GainSpec)
    assert design.K == ((-0.0007, 0.0, -0.0469, 0.0), (0.0, -0.0007, 0.0, -0.0469))
    assert (design.alpha, design.eta, design.mu1, design.mu2) == (0.04, 0.04, 4.0, 0.3)
    s51 = load_scenario(SCENARIO_DIR / "paper-5.1-formation-case1-printed.toml")
    assert s51.robot("f1").design.K[0][2] == -0.0420
    assert s51.robot("f1").sigma == 0.005
    s52 = load_scenario(SCENARIO_DIR / "paper-5.2-formation-case2-printed.toml")
    assert {r.design.K[0][0] for r in s52.robots} == {-1.6724}
    assert s52.ticks == 6000


# ---------------------------------------------------------------------------------------
# Bad files
# ---------------------------------------------------------------------------------------

BAD_CASES = [
    pytest.param(
        _edit(("dt = 0.01", "dtt = 0.01")),
        "sim.dtt",
        r"unknown key \(did you mean 'dt'\?\)",
        id="unknown-key-nested",
    ),
    pytest.param(
        _edit(('name = "base"', 'name = "base"\ncolour = "red"')),
        "colour",
        "unknown key",
        id="unknown-key-top",
    ),
    pytest.param(
        _edit(("[sim]", "[simm]")),
        "simm",
        r"unknown key \(did you mean 'sim'\?\) \(and 1 more error\)",
        id="unknown-table",
    ),
    pytest.param(
        _edit(("sigma = 0.05", "sigma = 0.05\nsigmaa = 1.0")),
        "robot[1] (f1).sigmaa",
        "unknown key",
        id="unknown-key-robot",
    ),
    pytest.param(
        _edit(("rate = 1.0 }", "rate = 1.0, rat = 2 }")),
        "robot[1] (f1).offset.rat",
        "unknown key",
        id="unknown-key-union",
    ),
    pytest.param(
        _edit(("from = [", "from_ = [")),
        "robot[1] (f1).offset.from_",
        "unknown key",
        id="python-name-in-file",
    ),
    pytest.param(
        _edit(('name = "base"', 'name = "base"\nrobots = []')),
        "robots",
        "unknown key",
        id="python-name-robots",
    ),
    pytest.param(
        _edit(("dt = 0.01", 'dt = "0.01"')),
        "sim.dt",
        "must be a number, got string '0.01'",
        id="wrong-type-float",
    ),
    pytest.param(
        _edit(("seed = 3", "seed = 3.5")),
        "sim.seed",
        "must be an integer, got float 3.5",
        id="wrong-type-int",
    ),
    pytest.param(
        _edit(("sigma = 0.05", "sigma = true")),
        "robot[1] (f1).sigma",
        "must be a number, got boolean True",
        id="wrong-type-bool-as-float",
    ),
    pytest.param(
        _edit(("sigma = 0.05", 'sigma = 0.05\nfeedforward = "yes"')),
        "robot[1] (f1).feedforward",
        "must be true or false, got string 'yes'",
        id="wrong-type-bool",
    ),
    pytest.param(
        _edit(("[sim]\ndt = 0.01\nduration = 1.0\nseed = 3\n", 'sim = "fast"\n')),
        "sim",
        "must be a table, got string 'fast'",
        id="wrong-type-table",
    ),
    pytest.param(
        _edit(("start = { x = -2.0, y = 0.0 }", 'start = "behind"')),
        "robot[2] (f2).start",
        "must be a table",
        id="wrong-type-start",
    ),
    pytest.param(
        _edit(("dt = 0.01", "dt = -0.01")),
        "sim.dt",
        "must be > 0, got -0.01",
        id="out-of-range",
    ),
    pytest.param(
        _edit(("sigma = 0.05", "sigma = -0.05")),
        "robot[1] (f1).sigma",
        "must be >= 0, got -0.05",
        id="out-of-range-sigma",
    ),
    pytest.param(
        _edit(("dt = 0.01", "dt = nan")),
        "sim.dt",
        "must be a finite number, got nan",
        id="not-finite",
    ),
    pytest.param(
        _edit(("radius = 2.0", "radius = inf")),
        "robot[0] (leader).reference.radius",
        "must be a finite number, got inf",
        id="not-finite-nested",
    ),
    pytest.param(
        _edit(("duration = 1.0", "duration = 0.001")),
        "sim.duration",
        r"must be at least one step dt \(0.01\), got 0.001",
        id="shorter-than-one-tick",
    ),
    pytest.param(
        _edit(("seed = 3\n", "")),
        "sim.seed",
        "required field missing",
        id="missing-required",
    ),
    pytest.param(
        _edit(('[[robot]]\nid = "leader"\n', "[[robot]]\n")),
        "robot[0].id",
        "required field missing",
        id="missing-id",
    ),
    pytest.param(
        _edit(("start = { x = 0.0, y = 0.0, theta = 0.5 }", "start = { y = 0.0 }")),
        "robot[0] (leader).start.x",
        "required field missing",
        id="missing-required-nested",
    ),
    pytest.param(
        _edit(('id = "f1"\nfollows = "leader"', 'id = "f1"\nfollows = "ghost"')),
        "robot[1] (f1).follows",
        r"'ghost' names no robot \(ids: leader, f1, f2\)",
        id="follows-missing-robot",
    ),
    pytest.param(
        _edit(('follows = "f1"', 'follows = "f2"')),
        "robot[2] (f2).follows",
        "a robot cannot follow itself",
        id="follows-itself",
    ),
    pytest.param(
        _edit(('follows = "leader"', 'follows = "f2"')),
        "robot[1] (f1).follows",
        "cycle in follows: f1 -> f2 -> f1",
        id="cycle",
    ),
    pytest.param(
        _edit(
            ('follows = "leader"', 'follows = "f2"'),
            ('follows = "f1"', 'follows = "leader"'),
            ('[[robot]]\nid = "leader"\n', '[[robot]]\nid = "leader"\nfollows = "f1"\n'),
            (
                'reference = { kind = "circle", center = [0.0, 0.0], radius = 2.0, omega = 0.025 }',
                'offset = { kind = "constant", value = [1.0, 0.0] }',
            ),
        ),
        "robot",
        "no leader .*; cycle in follows: leader -> f1 -> f2 -> leader",
        id="no-leader",
    ),
    pytest.param(
        _edit(
            ('id = "f2"\nfollows = "f1"', 'id = "f2"'),
            (
                'offset = { kind = "constant", value = [-1.0, 0.0] }',
                'reference = { kind = "ramp", start = [0, 0], velocity = [1, 0] }',
            ),
        ),
        "robot[2] (f2).follows",
        "two leaders: leader, f2",
        id="two-leaders",
    ),
    pytest.param(
        _edit(('id = "f2"', 'id = "f1"')),
        "robot[2] (f1).id",
        r"duplicate id 'f1' \(also robot\[1\]\)",
        id="duplicate-ids",
    ),
    pytest.param(
        _edit(('id = "f2"', 'id = "f/2"')),
        "robot[2].id",
        re.escape("must match ^[A-Za-z0-9_-]{1,64}$") + ".*got 'f/2'",
        id="bad-id-characters",
    ),
    pytest.param(
        _edit(('id = "f2"', f'id = "{"x" * 65}"')),
        "robot[2].id",
        "must match",
        id="id-too-long",
    ),
    pytest.param(
        _edit(("schema = 1", "schema = 2")),
        "schema",
        "unsupported schema version 2, this code reads 1",
        id="schema-version",
    ),
    pytest.param(
        _edit(("schema = 1\n", "")),
        "schema",
        "required field missing",
        id="schema-missing",
    ),
    pytest.param(
        _edit((GAIN, GAIN.replace("-1.0, 0.0, -1.0, 0.0]", "-1.0, 0.0, -1.0]"))),
        "robot[1] (f1).design.K",
        r"must be a 2x4 matrix .*got 2 row\(s\) of length \[3, 4\]",
        id="bad-K-row",
    ),
    pytest.param(
        _edit((GAIN, 'design = { method = "gain", K = [[-1.0, 0.0, -1.0, 0.0]] }')),
        "robot[1] (f1).design.K",
        r"must be a 2x4 matrix .*got 1 row\(s\)",
        id="bad-K-rows",
    ),
    pytest.param(
        _edit((GAIN, GAIN.replace("-1.0, 0.0, -1.0, 0.0]", '-1.0, 0.0, -1.0, "a"]'))),
        "robot[1] (f1).design.K[0][3]",
        "must be a number, got string 'a'",
        id="bad-K-entry",
    ),
    pytest.param(
        _edit(
            (
                'offset = { kind = "constant", value = [-1.0, 0.0] }',
                'offset = { kind = "constant", value = [-1.0, 0.0] }\n'
                'reference = { kind = "ramp", start = [0, 0], velocity = [1, 0] }',
            )
        ),
        "robot[2] (f2).reference",
        "not allowed on a follower",
        id="reference-on-follower",
    ),
    pytest.param(
        _edit(('offset = { kind = "constant", value = [-1.0, 0.0] }\n', "")),
        "robot[2] (f2).offset",
        "required for a follower",
        id="missing-offset",
    ),
    pytest.param(
        _edit(
            (
                "start = { x = 0.0, y = 0.0, theta = 0.5 }",
                "start = { x = 0.0, y = 0.0 }\nsigma = 0.1",
            )
        ),
        "robot[0] (leader).sigma",
        "must be 0 on the leader",
        id="sigma-on-leader",
    ),
    pytest.param(
        _edit(
            (
                "start = { x = 0.0, y = 0.0, theta = 0.5 }",
                'start = { x = 0.0, y = 0.0 }\noffset = { kind = "constant", value = [1, 1] }',
            )
        ),
        "robot[0] (leader).offset",
        "not allowed on the leader",
        id="offset-on-leader",
    ),
    pytest.param(
        _edit(("reference = { kind", "# reference = { kind")),
        "robot[0] (leader).reference",
        "is the leader and needs a reference",
        id="leader-without-reference",
    ),
    pytest.param(
        _edit((GAIN, GAIN.replace("] }", "], alpha = 0.04, eta = 0.04 }"))),
        "robot[1] (f1).design.eta",
        r"given without mu1, mu2 \(eta, mu1 and mu2 go together\)",
        id="eta-without-mu",
    ),
    pytest.param(
        _edit((GAIN, GAIN.replace("] }", "], eta = 0.04, mu1 = 4, mu2 = 0.3 }"))),
        "robot[1] (f1).design.alpha",
        "required when eta, mu1 and mu2 are given",
        id="eta-without-alpha",
    ),
    pytest.param(
        _edit((GAIN, GAIN.replace("] }", "], b = 1.55 }"))),
        "robot[1] (f1).design.alpha",
        "required when b is given",
        id="b-without-alpha",
    ),
    pytest.param(
        _edit(("low = 0.0, high = 2e-5", "low = 1e-5, high = 0.0")),
        "sensors.position.high",
        r"must be >= low \(1e-05\), got 0.0",
        id="uniform-high-below-low",
    ),
    pytest.param(
        _edit(('dist = "normal", std = 1e-3', 'dist = "gaussian", std = 1e-3')),
        "sensors.velocity",
        "'dist' must be one of 'none', 'uniform', 'normal', got 'gaussian'",
        id="unknown-dist",
    ),
    pytest.param(
        _edit(('method = "noise"', 'method = "lqr"')),
        "robot[2] (f2).design",
        "'method' must be one of 'decay', 'input-bound', 'noise', 'gain', got 'lqr'",
        id="unknown-method",
    ),
    pytest.param(
        _edit(('kind = "circle", ', "")),
        "robot[0] (leader).reference",
        "missing the key 'kind'",
        id="missing-kind",
    ),
    pytest.param(
        _edit(("to = [-0.5, 0.0]", "to = [-0.5, 0.0, 1.0]")),
        "robot[1] (f1).offset.to",
        r"must be \[x, y\] \(exactly 2 numbers\), got 3 items",
        id="vec2-length",
    ),
    pytest.param(
        _edit(("omega = 0.025", "omega = 0")),
        "robot[0] (leader).reference.omega",
        "must be nonzero",
        id="omega-zero",
    ),
    pytest.param(
        _edit(("seed = 3", "seed = -1")),
        "sim.seed",
        "must be >= 0, got -1",
        id="negative-seed",
    ),
    pytest.param(
        _edit(('name = "base"', 'name = "  "')),
        "name",
        "must not be empty",
        id="empty-name",
    ),
    pytest.param(
        _edit(("dt = 0.01\nduration = 1.0", "dt = -1\nduration = -1")),
        "sim.dt",
        r"must be > 0, got -1 \(and 1 more error\)",
        id="several-errors",
    ),
]


@pytest.mark.parametrize(("text", "path", "what"), BAD_CASES)
def test_bad_file_gives_one_clear_line(tmp_path: Path, text: str, path: str, what: str) -> None:
    file_name, message = _error_of(tmp_path, text)
    assert "\n" not in message
    assert message.startswith(f"{file_name}: {path}: "), message
    assert re.search(what, message), message
    assert "pydantic" not in message.lower()
    assert "errors.pydantic.dev" not in message


def test_the_message_format_of_the_brief() -> None:
    text = _edit(('id = "f1"\nfollows = "leader"', 'id = "f1"\nfollows = "ghost"'))
    with pytest.raises(
        ScenarioError,
        match=re.escape("scenarios/x.toml: robot[1] (f1).follows: 'ghost' names no robot"),
    ):
        parse_scenario(text, "scenarios/x.toml")
    with pytest.raises(ScenarioError, match=re.escape("scenarios/x.toml: sim.dtt: unknown key")):
        parse_scenario(_edit(("dt = 0.01", "dtt = 0.01")), "scenarios/x.toml")
    with pytest.raises(
        ScenarioError, match=re.escape("scenarios/x.toml: sim.dt: must be > 0, got -0.01")
    ):
        parse_scenario(_edit(("dt = 0.01", "dt = -0.01")), "scenarios/x.toml")


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nowhere.toml"
    with pytest.raises(ScenarioError, match=r"nowhere\.toml: cannot read scenario file: ") as info:
        load_scenario(path)
    assert str(path) in str(info.value)
    assert "\n" not in str(info.value)


def test_directory_instead_of_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read scenario file"):
        load_scenario(tmp_path)


def test_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(ScenarioError, match=r"latin1\.toml: not UTF-8 text"):
        load_scenario(path)


def test_toml_syntax_error(tmp_path: Path) -> None:
    file_name, message = _error_of(tmp_path, _edit(("dt = 0.01", "dt = 0.01 0.02")))
    assert message.startswith(f"{file_name}: TOML syntax error: ")
    assert "line 5" in message
    assert "\n" not in message


def test_errors_chain_nothing() -> None:
    """Neither a pydantic ValidationError nor a TOMLDecodeError escapes or is chained."""
    for text in (_edit(("dt = 0.01", "dt = -1")), "dt = = 1"):
        with pytest.raises(ScenarioError) as info:
            parse_scenario(text, "x.toml")
        assert info.value.__cause__ is None
        assert info.value.__suppress_context__
        assert isinstance(info.value, PlatoonError) and isinstance(info.value, ValueError)


# ---------------------------------------------------------------------------------------
# Model behaviour and convenience API
# ---------------------------------------------------------------------------------------


def test_defaults() -> None:
    scn = parse_scenario(BASE, "base.toml")
    assert scn.schema_version == 1
    assert scn.description == ""
    assert scn.limits.accel == DEFAULT_ACCEL_LIMIT
    assert scn.sensors.heading == NoNoise()
    leader, f1, f2 = scn.robots
    assert leader.start.v == 0.0 and f1.start.theta == 0.0
    assert f1.rho == DEFAULT_RHO and f1.v_min == DEFAULT_V_MIN
    assert f1.feedforward is False and f2.sigma == 0.0
    assert leader.design.margin == DEFAULT_LMI_MARGIN
    assert isinstance(leader.reference, CircleRef) and leader.reference.phase == 0.0
    assert isinstance(scn.sensors.velocity, NormalNoise) and scn.sensors.velocity.mean == 0.0


def test_ints_are_accepted_as_floats() -> None:
    scn = parse_scenario(_edit(("duration = 1.0", "duration = 2")), "x.toml")
    assert scn.sim.duration == 2.0 and isinstance(scn.sim.duration, float)
    assert scn.ticks == 200


def test_roles_and_chain() -> None:
    scn = parse_scenario(BASE, "base.toml")
    assert scn.leader.id == "leader"
    assert [r.role for r in scn.robots] == ["leader", "follower", "follower"]
    assert scn.robots[0].is_leader and not scn.robots[1].is_leader
    assert scn.predecessor("f2") == "f1"
    assert scn.predecessor("leader") is None
    assert scn.robot("f1").follows == "leader"
    with pytest.raises(KeyError):
        scn.robot("ghost")
    assert scn.chain_order() == ("leader", "f1", "f2")
    assert scn.ticks == 100


def test_chain_order_puts_predecessors_first_and_keeps_file_order() -> None:
    # File order: f2 (follows f1), b (follows leader), f1 (follows leader), leader.
    robots = [
        ("f2", "f1"),
        ("b", "leader"),
        ("f1", "leader"),
        ("leader", None),
    ]
    parts = ['schema = 1\nname = "order"\n[sim]\ndt = 0.1\nduration = 1\nseed = 0\n']
    for rid, follows in robots:
        parts.append(f'[[robot]]\nid = "{rid}"\nstart = {{ x = 0, y = 0 }}\n')
        parts.append('design = { method = "decay", alpha = 0.04 }\n')
        if follows is None:
            parts.append('reference = { kind = "ramp", start = [0, 0], velocity = [1, 0] }\n')
        else:
            parts.append(
                f'follows = "{follows}"\noffset = {{ kind = "constant", value = [-1, 0] }}\n'
            )
    scn = parse_scenario("".join(parts), "order.toml")
    assert [r.id for r in scn.robots] == ["f2", "b", "f1", "leader"]
    assert scn.chain_order() == ("leader", "b", "f1", "f2")
    assert scn.leader.id == "leader"


def test_delta_e() -> None:
    scn = parse_scenario(BASE, "base.toml")
    bp = 2e-5
    bv = NORMAL_NOISE_SIGMAS * 1e-3
    assert scn.sensors.delta_e() == pytest.approx(2 * bp**2 + 2 * bv**2)
    assert Sensors().delta_e() == 0.0
    sensors = Sensors(
        position=UniformNoise(dist="uniform", low=-3.0, high=1.0),
        velocity=NormalNoise(dist="normal", std=0.5, mean=-0.25),
        heading=UniformNoise(dist="uniform", low=0.0, high=100.0),  # not part of Δ_e
    )
    assert sensors.delta_e() == pytest.approx(2 * 9.0 + 2 * (NORMAL_NOISE_SIGMAS * 0.5 + 0.25) ** 2)


def test_with_overrides() -> None:
    scn = parse_scenario(BASE, "base.toml")
    same = scn.with_overrides()
    assert same == scn
    other = scn.with_overrides(seed=11)
    assert other.sim.seed == 11 and scn.sim.seed == 3
    assert other.sim.dt == scn.sim.dt and other.robots == scn.robots
    quiet = scn.with_overrides(noise_free=True)
    assert quiet.sensors == Sensors() and quiet.sensors.is_noise_free
    assert not scn.sensors.is_noise_free
    assert quiet.text == scn.text and quiet.source == "base.toml"
    with pytest.raises(ScenarioError, match=r"base\.toml: sim\.seed: must be an integer >= 0"):
        scn.with_overrides(seed=-1)


def test_equality_ignores_text_and_source() -> None:
    a = parse_scenario(BASE, "a.toml")
    b = parse_scenario(BASE + "\n# a trailing comment\n", "b.toml")
    assert a == b and hash(a) == hash(b)
    assert a.text != b.text and a.source != b.source
    assert a != a.with_overrides(seed=4)


def test_models_are_frozen() -> None:
    scn = parse_scenario(BASE, "base.toml")
    with pytest.raises(pydantic.ValidationError):
        scn.sim.dt = 0.1  # type: ignore[misc]
    with pytest.raises(pydantic.ValidationError):
        scn.name = "other"  # type: ignore[misc]
    gain = scn.robot("f1").design
    assert isinstance(gain, GainSpec)  # the union's tag chose the model
    with pytest.raises(pydantic.ValidationError):
        gain.K = ((0.0,) * 4, (0.0,) * 4)  # type: ignore[misc]


def test_python_construction_by_attribute_name() -> None:
    off = ExponentialOffset(kind="exponential", from_=(1, 2), to=(0, 0), rate=1.0)
    assert off.from_ == (1.0, 2.0)
    assert off == ExponentialOffset.model_validate(
        {"kind": "exponential", "from": [1, 2], "to": [0, 0], "rate": 1}
    )
    dumped = off.model_dump(by_alias=True)
    assert dumped["from"] == (1.0, 2.0)
