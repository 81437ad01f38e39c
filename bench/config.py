"""What ``ocra bench`` measures: the sections, sizes and solver settings of one run (``BenchConfig``)."""

from __future__ import annotations

from dataclasses import dataclass

from ..loss.terms import LossConfig


# the reference system's loss: its kind and the weights it runs the rx200 with (SPEC section 4:
# alpha 0.67, beta 0.33, gamma 2 alpha), the only ones it has; the reference rows of every bench
# run with these on every robot, whatever the robot's own YAML weights (the rx200's and so101's
# are not the paper's: docs/robots.md, five-joint arms)
REFERENCE_LOSS = LossConfig(kind="reference")


@dataclass(frozen=True)
class BenchConfig:
    """Sizes in frames / configurations; ``sections`` from ``ALL_SECTIONS``."""

    robots: tuple[str, ...] = ("rx200", "panda")
    device: str = "cpu"
    batch_sizes: tuple[int, ...] = (1, 64, 1024, 8192)
    stream_frames: int = 300
    stream_fps: float = 30.0
    warm_ks: tuple[int, ...] = (1, 8, 32)
    warm_lbfgs_iters: int = 30
    batch_k: int = 8
    batch_iters: int = 50  # L-BFGS iterations for the throughput runs
    cold_frames: int = 100  # random targets for the cold-start comparison
    fk_repeats: int = 5
    seed: int = 0
    sections: tuple[str, ...] = ("stream", "batch", "fk_grad", "cold_slsqp")  # QUICK below
    compare_reference: bool = False  # build the JAX/PyRoki reference (parity extra) and compare
    live_repeats: int = 3
    live_ms_iters: int = 60  # L-BFGS iterations of the live K=16 multi-start (at most)
    live_pause_ms: float = 0.0  # idle before each timed live frame (a node's timer wait; 0: back to back)
    offline_frames: int = 10000
    offline_chunk: int = 2048
    offline_k: int = 8
    quality_random: int = 400  # random reachable targets in the quality section
    quality_clip_frames: int | None = None  # frames per motion clip (None: all)
    quality_ks: tuple[int, ...] = (1, 8, 32)
    best_of: int = 256
    motion_dir: str | None = None  # default ../shared/motion
    backend: str = "auto"  # multi-start backend in the suite (LbfgsConfig.backend)
    quality_iters: int = 300
    quality_restart_every: int = 15
    fk_batch_sizes: tuple[int, ...] = (1, 64, 1024, 8192)

    def __post_init__(self) -> None:
        if not (0.0 <= self.live_pause_ms < 10_000.0):
            raise ValueError(f"live_pause_ms must be a number of ms in [0, 10000), got {self.live_pause_ms!r}")


QUICK = ("stream", "batch", "fk_grad", "cold_slsqp")
SUITE = ("live", "offline", "floor", "quality")
ALL_SECTIONS = QUICK + SUITE
