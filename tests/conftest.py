"""Test-session setup: BLAS single-threaded, as the service and the benchmarks run it
(set before any test module imports numpy; see planner_core/_threads.py)."""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from tests._browser import browser  # noqa: E402, F401  (the shared Chromium fixture)
