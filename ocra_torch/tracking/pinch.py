"""Gripper command from the hand: pinch ratio, hysteresis, majority-vote debounce (SPEC section 2)."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PinchConfig:
    close_below: float = 0.4  # ratio below this: closed
    open_above: float = 0.7  # ratio above this: open; in between the last state is kept
    vote_frames: int = 5  # majority vote over the last N hysteresis states; 1 turns the debounce off
    initially_open: bool = True

    def __post_init__(self) -> None:
        if not 0 < self.close_below < self.open_above:
            raise ValueError(
                f"pinch thresholds need 0 < close_below < open_above; got {self.close_below}, {self.open_above}"
            )
        if self.vote_frames < 1:
            raise ValueError(f"pinch vote_frames must be >= 1, got {self.vote_frames}")


def pinch_ratio(p_thumb_tip: np.ndarray, p_index_tip: np.ndarray, p_wrist: np.ndarray, p_index_mcp: np.ndarray) -> float:
    """``|thumb_tip - index_tip| / |wrist - index_mcp|``: scale-free; NaN for a degenerate hand."""
    den = float(np.linalg.norm(np.asarray(p_wrist) - p_index_mcp))
    if not den > 1e-9:
        return math.nan
    return float(np.linalg.norm(np.asarray(p_thumb_tip) - p_index_tip)) / den


class PinchDetector:
    """Open / closed from a stream of pinch ratios. State: the hysteresis state and the recent votes."""

    def __init__(self, cfg: PinchConfig = PinchConfig()) -> None:
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self._raw_open = self.cfg.initially_open
        self._votes: deque[bool] = deque(maxlen=self.cfg.vote_frames)
        self._open = self.cfg.initially_open

    @property
    def is_open(self) -> bool:
        return self._open

    def update(self, ratio: float | None) -> bool:
        """Feed one frame's ratio (None or NaN: no hand seen, nothing changes); returns open."""
        if ratio is None or not math.isfinite(ratio):
            return self._open
        if ratio < self.cfg.close_below:
            self._raw_open = False
        elif ratio > self.cfg.open_above:
            self._raw_open = True
        self._votes.append(self._raw_open)
        n_open = sum(self._votes)
        n_closed = len(self._votes) - n_open
        if n_open > n_closed:
            self._open = True
        elif n_closed > n_open:
            self._open = False
        return self._open  # a tie (even window, not yet full) keeps the output
