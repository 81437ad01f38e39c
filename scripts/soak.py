#!/usr/bin/env python3
"""Soak test of ocra_sim_node (not run in CI): the sim node fed by fake_skeleton_pub for a
chosen time, then a summary of memory, latency and deadline misses.

    .venv/bin/python scripts/soak.py --minutes 60 > /tmp/soak_60min.txt

It re-runs itself inside a loopback-only network namespace (``unshare -n``, needs root) with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a random ``ROS_DOMAIN_ID``, so no DDS traffic
leaves the machine. Inside, it starts the installed ``ocra_sim_node`` (``config/<robot>.yaml``)
and ``fake_skeleton_pub`` (``mode:=arc`` at ``--rate-hz``), and records in its own rclpy node:

- every skeleton the publisher sent (``/human/skeletal_data``);
- every command (``/ocra/commanded_joints``, whose header stamp is the stamp of the skeleton
  it was built from): latency = arrival here - that stamp (one machine, one clock);
- the node process's resident memory (``VmRSS`` of ``/proc/<pid>/status``) every
  ``--rss-every-s`` seconds, from the first command on (the warm-up is not counted).

A deadline miss is a command that arrived more than one frame period (1 / rate) after its
skeleton's stamp; a skeleton that got no command at all (the node skipped it because a solve
was still running, or it was lost) is counted apart as ``uncommanded``.

The last line of the output is ``SOAK_SUMMARY {json}`` (the same figures, machine-readable).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shlex
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
IN_NETNS = "OCRA_SOAK_IN_NETNS"
NETNS_SETUP = "ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo; exec "
SUMMARY_TAG = "SOAK_SUMMARY "
PERCENTILES = (50, 90, 95, 99, 99.9)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, required=True, help="how long to run after the node's first command")
    p.add_argument("--rate-hz", type=float, default=30.0, help="skeleton rate (default 30)")
    p.add_argument("--robot", default="rx200", help="robot name; config/<robot>.yaml is passed when it exists")
    p.add_argument("--rss-every-s", type=float, default=5.0, help="RSS sampling period (default 5 s)")
    p.add_argument("--startup-timeout-s", type=float, default=180.0, help="give up when no command came by then")
    a = p.parse_args(argv)
    if not a.minutes > 0 or not a.rate_hz > 0 or not a.rss_every_s > 0:
        p.error("--minutes, --rate-hz and --rss-every-s must be > 0")
    return a


# ---------------------------------------------------------------------- outside the namespace
def reexec_in_netns(argv: list[str]) -> int:
    """Run this script again inside a new loopback-only network namespace; its exit code."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        print("soak: error: unshare/ip not found (util-linux, iproute2): cannot isolate DDS on loopback", file=sys.stderr)
        return 2
    env = dict(os.environ)
    env[IN_NETNS] = "1"
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_DOMAIN_ID", str(random.randint(1, 100)))
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    env["PYTHONUNBUFFERED"] = "1"
    cmd = shlex.join([sys.executable, str(Path(__file__).resolve()), *argv])
    return subprocess.call(["unshare", "-n", "sh", "-c", NETNS_SETUP + cmd], env=env, cwd=REPO)


# ---------------------------------------------------------------------- inside the namespace
def rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def percentile_table(values: list[float]) -> dict[str, float]:
    import numpy as np

    if not values:
        return {}
    v = np.asarray(values)
    return {f"p{p:g}": float(np.percentile(v, p)) for p in PERCENTILES} | {"max": float(v.max()), "mean": float(v.mean())}


def summarize(a: argparse.Namespace, rec: dict, rss: list[tuple[float, int]], ran_s: float, node_exit: int | None) -> dict:
    period_s = 1.0 / a.rate_hz
    lat = rec["latency_s"]
    rss_mib = [kib / 1024.0 for _, kib in rss]
    return {
        "minutes_requested": a.minutes,
        "ran_s": ran_s,
        "rate_hz": a.rate_hz,
        "robot": a.robot,
        "skeletons": rec["skeletons"],
        "commands": len(lat),
        "uncommanded": max(rec["skeletons_since_first_cmd"] - len(lat), 0),
        "repeated_commands": rec["repeated_commands"],
        "deadline_s": period_s,
        "deadline_misses": sum(1 for x in lat if x > period_s),
        "latency_s": percentile_table(lat),
        "solve_time_s": percentile_table(rec["solve_s"]),
        "rss_mib": {
            "start": rss_mib[0] if rss_mib else None,
            "max": max(rss_mib) if rss_mib else None,
            "end": rss_mib[-1] if rss_mib else None,
            "samples": len(rss_mib),
        },
        "rss_series_mib": [[round(t, 1), round(kib / 1024.0, 1)] for t, kib in thin(rss, 13)],
        "node_alive_at_end": node_exit is None,
    }


def thin(samples: list, n: int) -> list:
    """At most ``n`` evenly spaced samples, the first and the last included."""
    if len(samples) <= n:
        return list(samples)
    idx = sorted({round(i * (len(samples) - 1) / (n - 1)) for i in range(n)})
    return [samples[i] for i in idx]


def print_summary(s: dict) -> None:
    ms = lambda d, k: f"{1e3 * d[k]:.1f}" if k in d else "-"  # noqa: E731
    lat, sol, rss = s["latency_s"], s["solve_time_s"], s["rss_mib"]
    print(f"soak: ocra_sim_node ({s['robot']}) fed at {s['rate_hz']:g} Hz for {s['ran_s'] / 60:.1f} min")
    print(f"skeletons {s['skeletons']}, commands {s['commands']}, uncommanded {s['uncommanded']}, "
          f"commands repeating a skeleton's stamp {s['repeated_commands']}")
    print("latency skeleton stamp -> command (ms): " + ", ".join(f"{k} {ms(lat, k)}" for k in lat if k != "mean"))
    print("solve time (ms): " + ", ".join(f"{k} {ms(sol, k)}" for k in sol if k != "mean"))
    print(f"deadline misses (latency > {1e3 * s['deadline_s']:.1f} ms): {s['deadline_misses']} of {s['commands']}")
    if rss["samples"]:
        print(f"node RSS (MiB): start {rss['start']:.1f}, max {rss['max']:.1f}, end {rss['end']:.1f} ({rss['samples']} samples)")
        print("node RSS over time (s: MiB): " + ", ".join(f"{t:g}: {m:g}" for t, m in s["rss_series_mib"]))
    print(f"node alive at the end: {s['node_alive_at_end']}")
    print(SUMMARY_TAG + json.dumps(s), flush=True)


def start_nodes(a: argparse.Namespace, bindir: Path) -> tuple[subprocess.Popen, subprocess.Popen]:
    params = []
    cfg = REPO / "config" / f"{a.robot}.yaml"
    if cfg.is_file():
        params += ["--params-file", str(cfg)]
    node = subprocess.Popen([str(bindir / "ocra_sim_node"), "--ros-args", *params, "-p", f"robot:={a.robot}"],
                            stdout=sys.stderr, stderr=sys.stderr)
    pub = subprocess.Popen([str(bindir / "fake_skeleton_pub"), "--ros-args", *params, "-p", "mode:=arc",
                            "-p", f"rate_hz:={a.rate_hz}"], stdout=sys.stderr, stderr=sys.stderr)
    return node, pub


def stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def soak(a: argparse.Namespace) -> int:
    import rclpy
    from geometry_msgs.msg import PoseArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    rec = {"skeletons": 0, "skeletons_since_first_cmd": 0, "latency_s": [], "solve_s": [], "first_cmd": None,
           "command_stamps": set(), "repeated_commands": 0}
    lock = threading.Lock()

    def on_skeleton(_msg) -> None:
        with lock:
            rec["skeletons"] += 1
            if rec["first_cmd"] is not None:
                rec["skeletons_since_first_cmd"] += 1

    def on_command(msg) -> None:
        t = time.time()
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        with lock:
            rec["repeated_commands"] += stamp_ns in rec["command_stamps"]  # one command per skeleton at most
            rec["command_stamps"].add(stamp_ns)
            if rec["first_cmd"] is None:
                rec["first_cmd"] = time.monotonic()
                return  # the first command came from the cold multi-start: not a steady-state figure
            rec["latency_s"].append(t - (msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec))

    def on_info(msg) -> None:
        labels = msg.layout.dim[0].label.split(",") if msg.layout.dim else []
        if "solve_time_s" in labels and rec["first_cmd"] is not None:
            rec["solve_s"].append(float(msg.data[labels.index("solve_time_s")]))

    node_proc, pub_proc = start_nodes(a, Path(sys.executable).parent)
    rclpy.init()
    node = Node("soak_recorder")
    node.create_subscription(PoseArray, "/human/skeletal_data", on_skeleton, 100)
    node.create_subscription(JointState, "/ocra/commanded_joints", on_command, 100)
    node.create_subscription(Float64MultiArray, "/ocra/solve_info", on_info, 100)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    rss: list[tuple[float, int]] = []
    t_first = None
    try:
        t0 = time.monotonic()
        while rec["first_cmd"] is None:
            if node_proc.poll() is not None or time.monotonic() - t0 > a.startup_timeout_s:
                print(f"soak: error: no command from ocra_sim_node within {a.startup_timeout_s:g} s "
                      f"(node exit code {node_proc.poll()})", file=sys.stderr)
                return 1
            time.sleep(0.1)
        t_first = rec["first_cmd"]
        end = t_first + 60.0 * a.minutes
        next_sample = t_first
        while time.monotonic() < end and node_proc.poll() is None:
            now = time.monotonic()
            if now >= next_sample:
                kib = rss_kib(node_proc.pid)
                if kib is not None:
                    rss.append((now - t_first, kib))
                next_sample += a.rss_every_s
            time.sleep(max(0.0, min(next_sample, end) - time.monotonic()))
        kib = rss_kib(node_proc.pid)
        if kib is not None:
            rss.append((time.monotonic() - t_first, kib))
        ran_s = time.monotonic() - t_first
        node_exit = node_proc.poll()
    finally:
        stop((pub_proc, node_proc))
        executor.shutdown()
        spin.join(5.0)
        rclpy.try_shutdown()
    with lock:
        print_summary(summarize(a, rec, rss, ran_s, node_exit))
    return 0 if node_exit is None else 1


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    a = parse_args(argv)
    if os.environ.get(IN_NETNS) != "1":
        return reexec_in_netns(argv)
    return soak(a)


if __name__ == "__main__":
    sys.exit(main())
