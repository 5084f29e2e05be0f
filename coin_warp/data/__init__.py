"""Observations (the one validated input), adapters for real tools' outputs, the synthetic world."""

from coin_warp.data.observations import Observations

__all__ = ["Observations"]
