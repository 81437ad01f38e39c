"""How the ROS 2 tests run: every test that starts DDS runs a driver script (the test file
itself, ``python tests/test_nodes_X.py --driver OUT.json``) inside a loopback-only network
namespace, with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; the driver starts the nodes and
writes what it measured as JSON, and the pytest test asserts on it. rclpy is never started
in the pytest process. The tests here check the harness itself: the namespace really has
only the loopback interface.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import os
import random
import shlex
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
NETNS_SETUP = "ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo; exec "


@functools.lru_cache(maxsize=None)
def _netns_problem() -> str | None:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "unshare/ip not found (util-linux, iproute2): cannot make a loopback-only network namespace"
    r = subprocess.run(["unshare", "-n", "sh", "-c", NETNS_SETUP + "true"], capture_output=True, text=True)
    if r.returncode != 0:
        return f"cannot create a network namespace (needs root): {r.stderr.strip()}"
    return None


def require_ros() -> None:
    """Skip unless rclpy (the ros2 extra) and network namespaces are available."""
    if importlib.util.find_spec("rclpy") is None:
        pytest.skip("rclpy not installed: pip install -e '.[ros2,ros2-test]' (scripts/dev.sh test does it)")
    problem = _netns_problem()
    if problem:
        pytest.skip(problem)


def ros_env() -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    # A fresh domain per run: Fast DDS's shared-memory transport is not namespaced.
    env["ROS_DOMAIN_ID"] = str(random.randint(1, 100))
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def in_netns(argv: list[str]) -> list[str]:
    """The command line that runs ``argv`` inside a new loopback-only network namespace."""
    return ["unshare", "-n", "sh", "-c", NETNS_SETUP + shlex.join(argv)]


def run_driver(test_file: str, out_json: Path, *args: str, timeout_s: float = 240.0) -> dict:
    """Run ``test_file``'s driver in a namespace; its JSON result plus its log under 'log'.

    The driver runs in a session of its own and writes its log to a file (not a pipe, which a
    node it started could hold open after it exits); when the driver ends, or after
    ``timeout_s``, whatever is left in its session is killed, so no node outlives its test."""
    require_ros()
    argv = [sys.executable, str(Path(test_file).resolve()), "--driver", str(out_json), *args]
    log_path = out_json.with_suffix(".log")
    timed_out = False
    with open(log_path, "w") as log_file:
        proc = subprocess.Popen(in_netns(argv), env=ros_env(), stdout=log_file, stderr=subprocess.STDOUT, text=True,
                                cwd=REPO, start_new_session=True)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            timed_out = True
        finally:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()
    log = log_path.read_text(errors="replace")
    if timed_out:
        pytest.fail(f"ROS driver {Path(test_file).name} did not finish in {timeout_s} s:\n{log[-6000:]}")
    if proc.returncode != 0 or not out_json.is_file():
        pytest.fail(f"ROS driver {Path(test_file).name} failed (exit {proc.returncode}):\n{log[-6000:]}")
    data = json.loads(out_json.read_text())
    data["log"] = log
    return data


def stop_process(proc: subprocess.Popen, sig: int = signal.SIGTERM, wait_s: float = 10.0) -> int:
    """Drivers: end a process they started (``sig``, then SIGKILL after ``wait_s``); its exit code."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(wait_s)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait()


def stop_spinning(executors, spins) -> None:
    """Drivers: shut down their rclpy executors, join the threads spinning them, end rclpy."""
    import rclpy

    for executor, spin in zip(executors, spins):
        executor.shutdown()
        spin.join(5.0)
    rclpy.try_shutdown()


def venv_script(name: str) -> str:
    """A console script installed beside this Python (the nodes' entry points)."""
    path = Path(sys.executable).parent / name
    if not path.exists():
        pytest.fail(f"{name} is not installed beside {sys.executable}; reinstall the project (pip install -e .)")
    return str(path)


def test_namespace_has_only_loopback():
    if _netns_problem():
        pytest.skip(_netns_problem())
    r = subprocess.run(in_netns(["ip", "-o", "link"]), capture_output=True, text=True, check=True)
    names = [line.split(":")[1].strip() for line in r.stdout.splitlines()]
    assert names == ["lo"], r.stdout
    r = subprocess.run(in_netns(["ip", "route", "show", "table", "all"]), capture_output=True, text=True, check=True)
    assert "224.0.0.0/4 dev lo" in r.stdout, r.stdout


def test_ros_env_limits_discovery_to_localhost():
    env = ros_env()
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert 1 <= int(env["ROS_DOMAIN_ID"]) <= 100
