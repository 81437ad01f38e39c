"""The one check of a torch device string (``--device``, ``device:`` in configs).

:func:`check_device` runs before any work: an unknown device type, a CUDA device without a
usable GPU, or a GPU index past the last one is a one-line ``ValueError`` naming the value
and what would work instead.
"""

from __future__ import annotations

import torch

DEVICE_TYPES = ("cpu", "cuda")


def check_device(spec: str | torch.device) -> str:
    """``spec`` (``cpu``, ``cuda``, ``cuda:N``) if this machine can run on it, else ValueError."""
    text = str(spec).strip()
    try:
        dev = torch.device(text)
    except (RuntimeError, ValueError, TypeError):
        raise ValueError(f"--device {text!r} is not a device; use one of {', '.join(DEVICE_TYPES)} (or cuda:N)") from None
    if dev.type not in DEVICE_TYPES:
        raise ValueError(f"--device {text!r} is not supported; use one of {', '.join(DEVICE_TYPES)} (or cuda:N)")
    if dev.type == "cuda":
        _check_cuda(text, dev)
    return text


def _check_cuda(text: str, dev: torch.device) -> None:
    if not torch.cuda.is_available():
        why = "this torch build has no CUDA support" if torch.version.cuda is None else "torch finds no CUDA GPU"
        raise ValueError(f"--device {text!r}: no usable GPU ({why}); use --device cpu")
    n = torch.cuda.device_count()
    if dev.index is not None and dev.index >= n:
        raise ValueError(f"--device {text!r}: there is no GPU {dev.index} (this machine has {n}: cuda:0 to cuda:{n - 1})")
