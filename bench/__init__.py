"""Benchmarks and quality measurement of ocra-torch (installed as ``ocra_torch.bench``): ``ocra bench``.

- ``run``: ``run_bench``, the sections of one ``ocra bench`` run (``config.BenchConfig``);
  ``quick``: the default sections; ``live``, ``offline``, ``fk``, ``local_minima``: the
  performance suite (``--compare-reference``), ``report`` its markdown; ``workloads``: the
  streams, sequences, random targets and clips they run on.
- ``quality``: ``ocra bench --quality``; ``offline_modes``: ``ocra bench --offline``.
- ``cli``: the ``ocra bench`` handler (its options are defined in ``ocra_torch.app.cli``).

Dependencies go one way: bench imports the library core, ``ocra_torch.offline`` and
``ocra_torch.parity`` (the reference, and ``parity.inputs`` shared with the parity suite);
none of those imports bench.
"""

from ..parity.inputs import smooth_stream
from .config import ALL_SECTIONS, QUICK, SUITE, BenchConfig
from .run import reference_chain_model, run_bench

__all__ = ["ALL_SECTIONS", "QUICK", "SUITE", "BenchConfig", "reference_chain_model", "run_bench", "smooth_stream"]
