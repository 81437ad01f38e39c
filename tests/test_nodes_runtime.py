"""nodes/runtime.run: a node told to stop by SIGTERM / SIGINT always stops, also while it is still
being built, and cleans up; a node whose shutdown hangs is ended after the grace period.

Driver (in a loopback-only namespace): small node processes built on ``run``, each sent a signal
at a chosen moment; it records their exit codes, how long they took to exit after the signal
and what they printed.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_nodes_harness import run_driver  # noqa: E402

NODE_SCRIPT = r'''
import sys, time
from rclpy.node import Node
from ocra_torch.nodes.runtime import run

case = sys.argv[1]

class Probe(Node):
    def __init__(self):
        super().__init__("runtime_probe")
        print("building", flush=True)
        if case == "slow_init":
            time.sleep(3.0)  # the signal arrives while the node is being built
        self.create_timer(0.05, lambda: None)
        print("built", flush=True)

    def shutdown(self):
        print("shutdown", flush=True)
        if case in ("hung_shutdown", "second_signal"):
            time.sleep(60.0)

grace = 1.5 if case == "hung_shutdown" else 30.0
sys.exit(run(Probe, [], exit_grace_s=grace))
'''

# case: (seconds after start to the first signal, signal, second signal after it or None)
CASES = {
    "spinning": (4.0, signal.SIGTERM, None),
    "ctrl_c": (4.0, signal.SIGINT, None),
    "slow_init": (2.0, signal.SIGTERM, None),
    "hung_shutdown": (4.0, signal.SIGTERM, None),
    "second_signal": (4.0, signal.SIGTERM, (0.5, signal.SIGINT)),
}


def executor_call_checks() -> dict:
    """nodes.actions.ExecutorCall in this process: a call runs on the executor thread, an error
    reaches the caller, and a call the executor did not start in time never runs later."""
    import threading

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from ocra_torch.nodes.actions import ExecutorCall

    rclpy.init()
    node = Node("executor_call_probe")
    call = ExecutorCall(node)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    out = {}
    ran = []
    try:
        call(lambda: ran.append("late"), 0.3)  # nothing spins: times out
    except TimeoutError:
        out["timeout"] = True
    executor.spin_once(timeout_sec=0.5)  # the executor runs now: the cancelled call must not
    out["cancelled_ran"] = bool(ran)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    out["thread_is_executor"] = call(lambda: threading.current_thread() is spin, 5.0)
    try:
        call(lambda: 1 / 0, 5.0)
    except ZeroDivisionError:
        out["error_passed"] = True
    executor.shutdown()
    spin.join(5.0)
    node.destroy_node()
    rclpy.try_shutdown()
    return out


def driver(out_path: str) -> None:
    checks = executor_call_checks()
    script = Path(out_path).with_suffix(".node.py")
    script.write_text(NODE_SCRIPT)
    procs = {}
    for case, (delay, sig, second) in CASES.items():  # all at once: the slowest sets the time
        procs[case] = (subprocess.Popen([sys.executable, str(script), case], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                        text=True), delay, sig, second)
    t0 = time.monotonic()
    events = sorted((delay, case) for case, (_, delay, _, _) in procs.items())
    sent = {}
    for delay, case in events:
        time.sleep(max(0.0, t0 + delay - time.monotonic()))
        proc, _, sig, second = procs[case]
        proc.send_signal(sig)
        sent[case] = time.monotonic()
        if second is not None:
            time.sleep(second[0])
            proc.send_signal(second[1])
    rec = {}
    for case, (proc, _, _, _) in procs.items():
        try:
            out, _ = proc.communicate(timeout=40)
            code = proc.returncode
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
            code = None
        rec[case] = {"code": code, "after_signal_s": time.monotonic() - sent[case], "out": out}
    rec["executor_call"] = checks
    Path(out_path).write_text(json.dumps(rec))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return run_driver(__file__, tmp_path_factory.mktemp("runtime") / "runtime.json", timeout_s=180)


def test_sigterm_and_ctrl_c_stop_a_spinning_node_cleanly(runs):
    for case in ("spinning", "ctrl_c"):
        r = runs[case]
        assert r["code"] == 0, r
        assert "built" in r["out"] and "shutdown" in r["out"], r
        assert "Traceback" not in r["out"], r


def test_a_signal_while_the_node_is_being_built_stops_it_once_built(runs):
    r = runs["slow_init"]
    assert r["code"] == 0, r
    lines = r["out"].split()
    assert lines.index("building") < lines.index("built") < lines.index("shutdown"), r
    assert r["after_signal_s"] < 12.0, r  # the rest of the build (1 s here) and the shutdown, not the grace period


def test_a_hung_shutdown_ends_after_the_grace_period_and_a_second_signal_at_once(runs):
    hung = runs["hung_shutdown"]
    assert hung["code"] == 128 + signal.SIGTERM, hung
    assert "shutdown" in hung["out"] and "no clean shutdown" in hung["out"], hung
    assert 1.0 < hung["after_signal_s"] < 15.0, hung  # grace 1.5 s, not the 60 s the shutdown hangs for
    twice = runs["second_signal"]
    assert twice["code"] == 128 + signal.SIGINT, twice
    assert twice["after_signal_s"] < 15.0, twice  # grace 30 s: the second signal ended it


def test_executor_call_runs_on_the_executor_and_never_late(runs):
    assert runs["executor_call"] == {"timeout": True, "cancelled_ran": False, "thread_is_executor": True, "error_passed": True}


if __name__ == "__main__" and "--driver" in sys.argv:
    driver(sys.argv[sys.argv.index("--driver") + 1])
