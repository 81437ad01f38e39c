"""Start, spin and stop a node the same way for every executable.

Signals: rclpy's own handlers shut the context down from a signal at any moment, also while a
node is still being built; a node whose construction or shutdown then waited on the context
could outlive the signal (seen: a camera_tracker sent SIGTERM while starting kept running).
``run`` therefore installs its own SIGINT / SIGTERM handlers (rclpy's are off): the first signal
asks the spin loop to stop (checked every ``SPIN_PERIOD_S``; a node still being built is shut
down as soon as it exists) and starts a grace timer; if the process has not ended
``exit_grace_s`` later, or on a second signal, it exits at once (``os._exit``). A node that was
told to stop therefore always stops.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

SPIN_PERIOD_S = 0.1  # the spin loop checks for a stop request this often
EXIT_GRACE_S = 10.0  # a clean shutdown may take this long after the first signal


def _exit_after(grace_s: float, signum: int) -> None:
    time.sleep(grace_s)
    print(f"no clean shutdown {grace_s:g} s after signal {signum}: exiting now", file=sys.stderr, flush=True)
    os._exit(128 + signum)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _security_hint() -> str:
    if os.environ.get("ROS_SECURITY_ENABLE", "").lower() != "true":
        return ""
    return (f" (ROS_SECURITY_ENABLE=true, strategy {os.environ.get('ROS_SECURITY_STRATEGY', 'Permissive')!r}, keystore "
            f"{os.environ.get('ROS_SECURITY_KEYSTORE', '')!r}: the node's enclave must exist in the keystore and "
            "Fast DDS must be built with security; see docs/ros.md, Security)")


def run(node_cls, args: list[str] | None = None, exit_grace_s: float = EXIT_GRACE_S, **node_kwargs) -> int:
    """``rclpy.init(args)``, spin ``node_cls(**node_kwargs)`` until SIGINT / SIGTERM or shutdown,
    clean up (module docstring). Returns 0, or 2 after a configuration error (bad parameter,
    unknown robot, a node that rcl cannot create, e.g. a missing SROS2 enclave), which is
    printed as one line."""
    import rclpy
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    stop = threading.Event()
    previous = {}

    def on_signal(signum, _frame) -> None:
        if stop.is_set():
            os._exit(128 + signum)  # a second signal: leave at once
        stop.set()
        threading.Thread(target=_exit_after, args=(exit_grace_s, signum), name="exit-grace", daemon=True).start()

    node = None
    try:
        try:
            if threading.current_thread() is threading.main_thread():
                previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
                rclpy.init(args=sys.argv if args is None else args, signal_handler_options=SignalHandlerOptions.NO)
            else:  # signals reach only the main thread: leave them to rclpy
                rclpy.init(args=sys.argv if args is None else args)
            node = node_cls(**node_kwargs)
        except (ValueError, FileNotFoundError, ImportError) as exc:
            print(f"{node_cls.__name__}: error: {exc}", file=sys.stderr)
            return 2
        except _rclpy.RCLError as exc:  # e.g. SROS2: no enclave, bad credentials, Fast DDS without security
            print(f"{node_cls.__name__}: error: cannot create the node: {_one_line(exc)}{_security_hint()}", file=sys.stderr)
            return 2
        # Callbacks only validate and store (the control nodes solve on a thread of their own),
        # so one executor thread suffices; rclpy's MultiThreadedExecutor costs about 5x the CPU
        # per callback (measured: 12 % vs 2.2 % of a core at 60 callbacks/s), which a solve
        # sharing the GIL then loses.
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            while not stop.is_set() and rclpy.ok():
                executor.spin_once(timeout_sec=SPIN_PERIOD_S)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        return 0
    finally:
        if node is not None:
            if hasattr(node, "shutdown"):
                node.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
