"""``platoon bench``: the harness works (``--quick``), and its scenarios are what they claim.

No timing is asserted: these machines are shared and noisy. The figures themselves are
read in docs/performance.md.
"""

from __future__ import annotations

import json
from pathlib import Path

from helpers import run_cli

from platoon.protocol.scenario import load_scenario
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
    assert set(figs) == {"echo", "lockstep", "lmi", "realtime", "inprocess", "recorder", "view"}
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
    # A count of misses, and tick jitter whose 99th percentile is within its maximum.
    assert float(rt["deadline_misses"]["median"]).is_integer()
    assert rt["jitter_p99_ms"]["median"] <= rt["jitter_max_ms"]["median"]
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
