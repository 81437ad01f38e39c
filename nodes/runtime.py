"""Start, spin and stop a node the same way for every executable."""

from __future__ import annotations

import sys


def run(node_cls, args: list[str] | None = None, **node_kwargs) -> int:
    """``rclpy.init(args)``, spin ``node_cls(**node_kwargs)`` until Ctrl-C or shutdown, clean up.

    A configuration error (bad parameter, unknown robot) is printed as one line, exit code 2.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    rclpy.init(args=sys.argv if args is None else args)
    node = None
    try:
        try:
            node = node_cls(**node_kwargs)
        except (ValueError, FileNotFoundError, ImportError) as exc:
            print(f"{node_cls.__name__}: error: {exc}", file=sys.stderr)
            return 2
        # Callbacks only validate and store (the control nodes solve on a thread of their own),
        # so one executor thread suffices; rclpy's MultiThreadedExecutor costs about 5x the CPU
        # per callback (measured: 12 % vs 2.2 % of a core at 60 callbacks/s), which a solve
        # sharing the GIL then loses.
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            executor.spin()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        return 0
    finally:
        if node is not None:
            if hasattr(node, "shutdown"):
                node.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
