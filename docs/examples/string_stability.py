"""Measure how errors grow along a chain: docs/string-stability.md's figures and tables.

For N = 4, 8, 16 and 32 robots, the paper's law and the string-stable one, without faults
and with 50 ms and 100 ms delay or 20 % loss on every robot's command link, run the chain
of :mod:`chain` in-process and keep every follower's peak and steady-state position error
(summary.json's ``string`` section)::

    python docs/examples/string_stability.py --out /tmp/string   # about 15 min on 2 cores

writes ``results.json``, and ``docs/img/string-stability.{png,svg}`` with ``--figures``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from chain import chain_toml

SIZES = (4, 8, 16, 32)
LAWS = ("paper", "string-stable")
#: Condition name → the [[fault]] tables appended to the scenario.
CONDITIONS = {
    "clean": "",
    "delay 50 ms": '\n[[fault]]\nkind = "delay"\nrobot = "*"\nlink = "cmd"\ndelay = 0.05\n',
    "delay 100 ms": '\n[[fault]]\nkind = "delay"\nrobot = "*"\nlink = "cmd"\ndelay = 0.1\n',
    "loss 20 %": '\n[[fault]]\nkind = "drop"\nrobot = "*"\nlink = "cmd"\np = 0.2\n',
}


def one(n: int, law: str, condition: str, out: Path) -> dict:
    """Run one chain in-process; its string section, verdict and wall time."""
    import platoon

    path = out / f"chain-{n}-{law}-{condition.replace(' ', '').replace('%', '')}.toml"
    path.write_text(chain_toml(n, law) + CONDITIONS[condition])
    t0 = time.perf_counter()
    result = platoon.run(path, in_process=True, out=out / path.stem)
    wall = time.perf_counter() - t0
    summary = json.loads((result.out_dir / "summary.json").read_text())
    return {
        "n": n,
        "law": law,
        "condition": condition,
        "verdict": summary["verdict"],
        "wall_s": wall,
        "string": summary["string"],
    }


def prefixes_agree(results: list[dict]) -> bool:
    """Whether every shorter chain's errors are the first links of the 32-robot chain's.

    They should be, bit for bit: each robot's noise has its own named stream, and no robot's
    motion depends on the robots behind it.
    """
    longest = {(r["law"], r["condition"]): r for r in results if r["n"] == max(SIZES)}
    for r in results:
        ref = longest[r["law"], r["condition"]]["string"]["links"]
        if r["string"]["links"] != ref[: len(r["string"]["links"])]:
            return False
    return True


def figures(results: list[dict], img: Path) -> None:
    """Peak and steady error against the follower's index, one panel per condition.

    Only the longest chain is drawn: the shorter ones are its first links
    (:func:`prefixes_agree`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(SIZES)
    fig, axes = plt.subplots(2, len(CONDITIONS), figsize=(16, 7), sharex=True)
    for col, cond in enumerate(CONDITIONS):
        for row, what in enumerate(("peak_error", "steady_error")):
            ax = axes[row][col]
            for r in results:
                if r["condition"] != cond or r["n"] != n:
                    continue
                errs = [link[what] for link in r["string"]["links"]]
                style = "o-" if r["law"] == "paper" else "s--"
                ax.semilogy(range(1, len(errs) + 1), errs, style, ms=3, label=r["law"])
            ax.set_title(f"{cond}: {what.replace('_', ' ')}")
            ax.grid(True, which="both", alpha=0.3)
            if row == 1:
                ax.set_xlabel("follower index i")
            if col == 0:
                ax.set_ylabel("position error, m")
    axes[0][0].legend()
    fig.suptitle(f"{n}-robot chain: per-follower position error (in-process, seed 7)")
    fig.tight_layout()
    for ext in ("png", "svg"):
        fig.savefig(img / f"string-stability.{ext}", dpi=110)


def markdown(results: list[dict]) -> str:
    """The tables of docs/string-stability.md."""
    out = [
        "| N | law | condition | verdict | peak f1 → last, mm | max peak ratio | "
        "steady f1 → last, mm | max steady ratio | links with ratio > 1 (peak, steady) | "
        "last slot distance, mm |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        links = r["string"]["links"]
        pk = [x["peak_error"] * 1e3 for x in links]
        sd = [x["steady_error"] * 1e3 for x in links]
        pr = [x["peak_ratio"] for x in links[1:]]
        sr = [x["steady_ratio"] for x in links[1:]]
        slot = r["string"]["slot_distance"][links[-1]["robot"]]["steady"] * 1e3
        out.append(
            f"| {r['n']} | {r['law']} | {r['condition']} | {r['verdict']} | "
            f"{pk[0]:.3g} → {pk[-1]:.3g} | {max(pr):.3f} | {sd[0]:.3g} → {sd[-1]:.3g} | "
            f"{max(sr):.3f} | {sum(x > 1 for x in pr)}, {sum(x > 1 for x in sr)} of {len(pr)} | "
            f"{slot:.3g} |"
        )
    out.append("")
    n = max(SIZES)
    for what in ("peak", "steady"):
        out.append(
            f"| {what} ratio, N = {n} | "
            + " | ".join(f"{law}, {c}" for law in LAWS for c in CONDITIONS)
            + " |"
        )
        out.append("|---" * (1 + len(LAWS) * len(CONDITIONS)) + "|")
        rows = {(r["law"], r["condition"]): r["string"]["links"] for r in results if r["n"] == n}
        for i in range(n - 1):
            cells = []
            for law in LAWS:
                for c in CONDITIONS:
                    link = rows[law, c][i]
                    ratio = link[f"{what}_ratio"]
                    cells.append("—" if ratio is None else f"{ratio:.3f}")
            link = rows[LAWS[0], "clean"][i]
            out.append(f"| {link['robot']} / {link['follows']} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def main() -> None:
    """Run every case (two at a time) and write the results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="directory for the runs")
    parser.add_argument("--figures", action="store_true", help="write docs/img figures")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--markdown", type=Path, default=None, help="print the tables of an earlier results.json"
    )
    args = parser.parse_args()
    if args.markdown is not None:
        results = json.loads(args.markdown.read_text())
        print(f"shorter chains are prefixes of the longest: {prefixes_agree(results)}\n")
        print(markdown(results))
        if args.figures:
            figures(results, Path(__file__).parents[1] / "img")
        return
    out = args.out or Path(tempfile.mkdtemp(prefix="string-"))
    out.mkdir(parents=True, exist_ok=True)
    cases = [(n, law, c) for n in SIZES for law in LAWS for c in CONDITIONS]
    with ProcessPoolExecutor(args.jobs) as pool:
        results = list(pool.map(one, *zip(*cases, strict=True), [out] * len(cases)))
    (out / "results.json").write_text(json.dumps(results, indent=1))
    if args.figures:
        figures(results, Path(__file__).parents[1] / "img")
    print(out / "results.json")


if __name__ == "__main__":
    main()
