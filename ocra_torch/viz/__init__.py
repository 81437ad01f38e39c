"""Visualisation: rerun recordings (``write_rrd``, ``LiveLogger``, ``read_rrd``) and PNG plots (``write_plot``).

Needs the ``viz`` extra (rerun-sdk, matplotlib). Names are imported on first use, so
``import ocra_torch.viz`` works without rerun and a missing package is reported by the
function that needs it. See docs/visualisation.md.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_EXPORTS = {
    "write_rrd": "recording",
    "LiveLogger": "recording",
    "read_rrd": "reader",
    "RecordingContents": "reader",
    "JointTrack": "reader",
    "VizConfig": "layout",
    "write_plot": "plot",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'ocra_torch.viz' has no attribute {name!r}")
    return getattr(import_module(f".{module}", __name__), name)
