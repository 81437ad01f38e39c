"""The live frame end to end, alone in its process: ``Retargeter.solve`` with its defaults along
a robot's reachable stream, target in, command with its loss terms and EE error out
(``python bench/live_frame.py [--robots rx200,panda] [--frames 600] [--hypotheses]``).

The same loop as ``bench/live.py``'s ``retargeter_end_to_end`` row, without the other solvers
timed in between; one torch thread, as a live node runs it. ``--hypotheses``: with the
multi-hypothesis search (``RetargeterConfig(hypotheses=HypothesisConfig())``, off by default).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def frame_latency(name: str, frames: int, fps: float = 30.0, hypotheses: bool = False) -> dict:
    """Median, p99 and max (ms) of ``Retargeter.solve`` over the stream (the first frame excluded)."""
    from ocra_torch.bench.workloads import stream_targets
    from ocra_torch.retargeter import Retargeter, RetargeterConfig
    from ocra_torch.solvers.hypotheses import HypothesisConfig
    from ocra_torch.robots import load_robot

    model, cfg = load_robot(name)
    _, targets = stream_targets(model, frames)
    stream = [targets[k] for k in range(frames)]
    rt = Retargeter(model, cfg.loss, RetargeterConfig(hypotheses=HypothesisConfig() if hypotheses else None))
    rt.warm_up()
    times = []
    for k, target in enumerate(stream):
        t0 = time.perf_counter()
        res = rt.solve(target, t_s=k / fps)
        times.append(time.perf_counter() - t0)
        if not res.ok:
            raise RuntimeError(f"{name} frame {k}: {res.reason}")
    ms = np.asarray(times[1:]) * 1e3
    return {"robot": name, "median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max())}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="rx200,panda")
    p.add_argument("--frames", type=int, default=600)
    p.add_argument("--hypotheses", action="store_true", help="with the multi-hypothesis search")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    for name in args.robots.split(","):
        r = frame_latency(name, args.frames, hypotheses=args.hypotheses)
        print(f"{r['robot']}{' (with the search)' if args.hypotheses else ''}: Retargeter.solve median {r['median_ms']:.3f} ms, p99 {r['p99_ms']:.3f} ms, max {r['max_ms']:.3f} ms")


if __name__ == "__main__":
    main()
