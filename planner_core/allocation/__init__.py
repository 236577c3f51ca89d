"""Time allocation: segment durations from the minimum-time trapezoidal NLP (paper §VI)."""

from ._trapezoid import MAX_SEGMENT_S, MIN_SEGMENT_S, Allocation, allocate, map_ipopt_status

__all__ = ["MAX_SEGMENT_S", "MIN_SEGMENT_S", "Allocation", "allocate", "map_ipopt_status"]
