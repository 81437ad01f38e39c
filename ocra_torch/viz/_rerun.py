"""The optional rerun-sdk import, with an error that says how to install it."""

from __future__ import annotations

try:
    import rerun as rr  # noqa: F401
    import rerun.blueprint as rrb  # noqa: F401
except ImportError as exc:  # pragma: no cover - exercised only without the viz extra
    raise ImportError(
        "ocra_torch.viz recordings need rerun-sdk, which is not installed; "
        "install the viz extra: pip install -e '.[viz]' (or pip install 'ocra-torch[viz]')"
    ) from exc
