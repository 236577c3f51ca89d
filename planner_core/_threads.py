"""Single-threaded BLAS by default.

The planner's dense algebra is small (Cholesky and KKT solves of a few hundred unknowns,
Clarabel's PSD-cone factorisations of 5×5 Gram blocks through scipy's LAPACK). On such sizes
OpenBLAS threads only contend: on the 2-core benchmark machine the 11-waypoint plan took a
200 ms median with the default thread pool and 124 ms with one thread
(``tests/bench/bench_planner.py``). The pool size is read when numpy / scipy load their
OpenBLAS, so this must run before they are imported; a value the user has set wins.
"""

from __future__ import annotations

import os

BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS",)
"""Only OpenBLAS's own variable (numpy's and scipy's wheels bundle a pthreads OpenBLAS):
importing a library should not cap the OpenMP threads of everything else in the process.
The service (``server/__main__``), which owns its process, also sets OMP and MKL."""


def default_single_threaded_blas() -> None:
    """Set each BLAS thread-count variable to 1 unless it is already set."""
    for name in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(name, "1")


default_single_threaded_blas()
