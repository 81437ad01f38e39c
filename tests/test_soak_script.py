"""scripts/soak.py (the sim node soak, not part of CI) run for a few seconds: its summary parses
and holds plausible figures. It starts its own loopback-only network namespace."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_nodes_harness import REPO, require_ros, ros_env  # noqa: E402

SOAK = REPO / "scripts" / "soak.py"


def test_soak_for_a_few_seconds_prints_a_summary_that_parses():
    require_ros()
    env = ros_env()
    env.pop("OCRA_SOAK_IN_NETNS", None)
    r = subprocess.run([sys.executable, str(SOAK), "--minutes", "0.1", "--rss-every-s", "1"],
                       capture_output=True, text=True, timeout=300, cwd=REPO, env=env)
    assert r.returncode == 0, r.stderr[-4000:]
    lines = r.stdout.strip().splitlines()
    assert lines[-1].startswith("SOAK_SUMMARY "), r.stdout
    s = json.loads(lines[-1][len("SOAK_SUMMARY "):])
    assert s["node_alive_at_end"] and 5.5 <= s["ran_s"] < 30
    # The recorder may miss skeletons on a loaded machine (the publisher keeps 10), so the bound on
    # the commands is the publisher's clock and one command per skeleton stamp, not its own count.
    assert 0.3 * 30 * 6 < s["commands"] <= 30 * (s["ran_s"] + 1) and s["repeated_commands"] == 0
    lat = s["latency_s"]
    assert 0 < lat["p50"] <= lat["p95"] <= lat["p99"] <= lat["max"] < 5.0
    assert 0 <= s["deadline_misses"] <= s["commands"] and s["deadline_s"] == 1 / 30
    rss = s["rss_mib"]
    assert rss["samples"] >= 5 and 50 < rss["start"] <= rss["max"] and rss["end"] <= rss["max"]
    assert "latency skeleton stamp -> command (ms): p50" in r.stdout and "node RSS (MiB): start" in r.stdout


def test_soak_rejects_a_bad_duration():
    r = subprocess.run([sys.executable, str(SOAK), "--minutes", "0"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--minutes, --rate-hz and --rss-every-s must be > 0" in r.stderr
