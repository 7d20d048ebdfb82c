"""``platoon bench``: the harness works (``--quick``), and its scenarios are what they claim.

No timing is asserted: these machines are shared and noisy. The figures themselves are
read in docs/performance.md.
"""

from __future__ import annotations

import json
from pathlib import Path

from helpers import run_cli

from platoon.protocol.scenario import load_scenario
from platoon.tools.bench import hosts
from platoon.tools.bench.chain import chain_scenario
from platoon.tools.bench.runner import QUICK


def test_the_bench_chain_is_a_chain_of_n_robots(tmp_path: Path) -> None:
    for n in (1, 2, 10, 32):
        s = load_scenario(chain_scenario(tmp_path / f"c{n}.toml", n, 1.5))
        ids = [r.id for r in s.robots]
        assert ids == ["leader", *(f"f{i}" for i in range(1, n))]
        assert [r.follows for r in s.robots[1:]] == ids[:-1]
        assert s.ticks == 150


def test_quick_bench_measures_every_figure(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    done = run_cli("bench", "--quick", "-o", str(out))
    assert done.returncode == 0, done.stderr[-2000:]
    r = json.loads(out.read_text())
    m = r["machine"]
    assert m["cores"] >= 1 and m["cpu"] and m["python"] and m["zenoh"] and m["numpy"]
    figs = r["figures"]
    assert set(figs) == {
        "echo", "lockstep", "lmi", "realtime", "inprocess", "recorder", "view", "startup",
        "hosts",
    }  # fmt: skip
    for n in map(str, QUICK.ns):
        assert figs["echo"][n]["ticks_per_s"]["median"] > 0
        assert figs["echo"][n]["lean_ticks_per_s"]["median"] > 0
        row = figs["lockstep"][n]
        for key in ("ticks_per_s_rec", "ticks_per_s_norec", "startup_s_rec"):
            assert row[key]["median"] > 0, key
        assert row["round_trip_p99_us_rec"]["median"] >= row["round_trip_p50_us_rec"]["median"]
        assert row["recorded_gaps"]["max"] == 0
        assert r["derived"][n]["ratio_to_floor"] > 0 and r["derived"][n]["ratio_to_our_echo"] > 0
    assert set(figs["lmi"]) == {"decay", "input-bound", "noise", "verify-gain"}
    for row in figs["lmi"].values():
        assert row["cold_s"]["median"] > 0 and row["warm_s"]["median"] > 0
    rt = figs["realtime"]["3"]
    # Tick jitter whose 99th percentile is within its maximum.
    assert rt["jitter_p99_ms"]["median"] <= rt["jitter_max_ms"]["median"]
    for n in map(str, QUICK.startup_ns):
        fork, exec_ = figs["startup"][n]["fork"], figs["startup"][n]["exec"]
        # The fork runs had a template and forked agents; the exec runs neither.
        assert fork["template_ready_s"]["min"] > 0 and fork["median_fork_s"]["min"] > 0
        assert "template_ready_s" not in exec_ and "median_fork_s" not in exec_
        for row in (fork, exec_):
            assert row["startup_s"]["min"] > 0 and row["median_design_s"]["min"] > 0
            # A proportional share of a page is at most the page.
            assert row["rss_bytes"]["min"] >= row["pss_bytes"]["min"] > 0
    assert "Start-up to tick 0" in done.stdout
    assert figs["inprocess"]["3"]["ticks_per_s"]["median"] > 0
    # The recorder lost nothing: BLOCK congestion control on a reliable loopback link.
    assert figs["recorder"]["lost"]["max"] == 0 and figs["recorder"]["gaps"]["max"] == 0
    for n in map(str, QUICK.view_ns):
        row = figs["view"][n]
        assert all(row[f"ticks_per_s_{v}"]["median"] > 0 for v in ("off", "served", "watched"))
        # The client subscribed before tick 0 and read the run's frames.
        assert row["frames_watched"]["min"] >= QUICK.ticks
    assert "Lockstep (ticks/s)" in done.stdout and f"wrote {out}" in done.stdout
    assert "Live view" in done.stdout
    reason = hosts.unavailable_reason()
    if reason is not None:  # no namespaces here: the figure says why, and is no error
        assert figs["hosts"] == {"skipped": reason}
        assert f"Hosts: skipped: {reason}" in done.stdout
        return
    rt, ls = figs["hosts"]["realtime"], figs["hosts"]["lockstep"]
    for row in (rt, ls):
        # Every tick ran and was counted, over the four hosts' links.
        assert row["ticks"]["min"] == row["expected_ticks"]
        assert row["published"]["min"] > 0 and row["received"]["min"] > 0
        assert row["rejected"]["max"] == 0 and row["startup_s"]["min"] > 0
    assert rt["expected_ticks"] == round(QUICK.hosts_s / hosts.TICK_S)
    assert ls["expected_ticks"] == round(QUICK.hosts_lockstep_s / hosts.TICK_S)
    assert rt["jitter_p50_ms"]["median"] <= rt["jitter_p99_ms"]["median"]
    assert rt["jitter_p99_ms"]["median"] <= rt["jitter_max_ms"]["median"]
    assert ls["ticks_per_s"]["median"] > 0
    # The bench compared the lockstep trajectory with the in-process run, and it matched.
    assert ls["bit_identical"] == [True] * QUICK.reps
    assert "bit-identical to in-process" in done.stdout
