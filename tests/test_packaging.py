"""The distribution: one top-level import name, ``platoon``, in the wheel and once installed.

Builds the wheel from a copy of the tracked files (so the build leaves nothing in the work
tree), installs it without dependencies into a fresh virtual environment, and imports from
there. ``import platoon`` needs only the standard library (the API loads on first use), so
no dependency has to be installed to see what the wheel puts on ``sys.path``.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
import venv
import zipfile
from pathlib import Path

import pytest
from helpers import reserve_endpoint, short_scenario

ROOT = Path(__file__).resolve().parent.parent
#: Wall seconds for the wheel build (pip fetches the build backend) and the install.
BUILD_TIMEOUT_S = 240


def _source_copy(dest: Path) -> Path:
    """Copy the work tree's files that git does not ignore (else all but caches) to ``dest``."""
    try:
        listed = subprocess.run(
            ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
            cwd=ROOT,
            capture_output=True,
            check=True,
            timeout=30,
        ).stdout.decode()
        files = [f for f in listed.split("\0") if f]
    except (OSError, subprocess.CalledProcessError):
        files = [
            str(p.relative_to(ROOT))
            for p in ROOT.rglob("*")
            if p.is_file() and not {".git", ".venv", "__pycache__", "out"} & set(p.parts)
        ]
    for name in files:
        src = ROOT / name
        if src.is_file():
            target = dest / name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)
    return dest


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    src = _source_copy(tmp / "src")
    out = tmp / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(src)],
        check=True,
        timeout=BUILD_TIMEOUT_S,
    )
    (built,) = out.glob("*.whl")
    return built


def test_wheel_holds_one_top_level_name(wheel: Path) -> None:
    assert wheel.name.startswith("wmr_platoon-")
    with zipfile.ZipFile(wheel) as z:
        tops = {name.split("/", 1)[0] for name in z.namelist()}
        entry_points = next(n for n in z.namelist() if n.endswith("entry_points.txt"))
        scripts = z.read(entry_points).decode()
    dist_info = {t for t in tops if t.endswith(".dist-info")}
    assert tops - dist_info == {"platoon"}
    assert "platoon = platoon.tools.cli:main" in scripts


def test_wheel_holds_every_module_of_the_tree(wheel: Path) -> None:
    # pyproject lists the subpackages by hand (package-dir maps four folders into one
    # package; setuptools' automatic discovery does not do that). A subpackage left off
    # the list is missing from `pip install .` only, since an editable install reads the
    # tree: tools/verdict was, and the README's first command failed on an import.
    with (ROOT / "pyproject.toml").open("rb") as f:
        package_dir = tomllib.load(f)["tool"]["setuptools"]["package-dir"]
    expected = set()
    for package, folder in package_dir.items():
        for path in (ROOT / folder).rglob("*"):
            if path.suffix in {".py", ".typed"} and "__pycache__" not in path.parts:
                rel = path.relative_to(ROOT / folder).as_posix()
                expected.add(f"{package.replace('.', '/')}/{rel}")
    assert len(expected) > 100  # the mapping was read
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
    assert sorted(expected - names) == []


def _venv_with(wheel: Path, env_dir: Path) -> Path:
    """A fresh virtual environment at ``env_dir`` with ``wheel`` installed (no
    dependencies); its ``python``."""
    venv.create(env_dir, with_pip=True)
    python = env_dir / "bin" / "python"
    subprocess.run(
        [str(python), "-m", "pip", "install", "--no-deps", "-q", str(wheel)],
        check=True,
        timeout=BUILD_TIMEOUT_S,
    )
    return python


def _python(python: Path, code: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """``python -c CODE`` in ``cwd``, its output captured, with a time bound."""
    return subprocess.run(
        [str(python), "-c", code], cwd=cwd, capture_output=True, text=True, timeout=60
    )


def test_installed_wheel_imports_only_platoon(wheel: Path, tmp_path: Path) -> None:
    env_dir = tmp_path / "venv"
    python = _venv_with(wheel, env_dir)
    probe = (
        "import importlib.util as u, platoon\n"
        "print(platoon.__file__)\n"
        "for name in ('agents', 'tools', 'protocol', 'world'):\n"
        "    assert u.find_spec(name) is None, name\n"
    )
    done = _python(python, probe, tmp_path)
    assert done.returncode == 0, done.stderr
    assert str(env_dir) in done.stdout  # the installed copy, not the work tree
    failed = _python(python, "import agents", tmp_path)
    assert failed.returncode != 0
    assert "No module named 'agents'" in failed.stderr


def test_a_non_editable_install_runs_from_the_repository_root(wheel: Path, tmp_path: Path) -> None:
    # The README's first command: `pip install .`, then `platoon run` in the clone. A
    # platoon/ folder there (only __init__.py) once came first on sys.path: the agent
    # template failed with "No module named 'platoon.protocol'", and so did `import
    # platoon` in Python started at the root (the README's API example). The wheel goes
    # into a fresh venv; its dependencies come from this one's site-packages, added as
    # plain paths (a path line of a .pth file adds no .pth of its own, so the work tree's
    # editable finder stays out).
    env_dir = tmp_path / "venv"
    python = _venv_with(wheel, env_dir)
    got = _python(python, "import sysconfig; print(sysconfig.get_paths()['purelib'])", tmp_path)
    assert got.returncode == 0, got.stderr
    purelib = got.stdout.strip()
    deps = [p for p in sys.path if p.endswith("site-packages")]
    (Path(purelib) / "test-dependencies.pth").write_text("\n".join(deps) + "\n")
    scenario = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 1.0)
    argv = [str(env_dir / "bin" / "platoon"), "run", str(scenario), "--no-plots", "-q"]
    argv += ["--listen", reserve_endpoint(), "-o", str(tmp_path / "out")]
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode in (0, 8), done.stdout + done.stderr  # PASSED or NOT VERIFIED
    assert (tmp_path / "out" / "trajectory.npz").is_file()
    where = _python(python, "import platoon.tools.api as api; print(api.__file__)", ROOT)
    assert str(env_dir) in where.stdout, where.stdout + where.stderr  # the installed copy
