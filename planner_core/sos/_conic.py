"""A small conic-program builder and its solver backends.

The SOS planner assembles ``min ½ xᵀPx + qᵀx  s.t.  A x + s = b,  s ∈ K`` once, as sparse
triplets, with K a product of zero, nonnegative, second-order and PSD (triangle) cones.
Backends consume that one description, in the manner of cvxpy's solver interfaces: each
maps its own status codes onto :class:`ConicStatus`.

- :class:`ClarabelBackend` hands the assembled matrices straight to Clarabel (no
  modelling layer: this is the fast path, a few ms per plan).
- :class:`CvxpyBackend` rebuilds the same program in cvxpy and solves it with Clarabel
  through cvxpy: an independent reference for tests, slower by the modelling overhead.
"""

from __future__ import annotations

import abc
import dataclasses
import enum
import functools
import time

import numpy as np
import scipy.sparse as sp

SQRT2 = float(np.sqrt(2.0))


class ConicStatus(str, enum.Enum):
    """Backend-independent outcome of a conic solve."""

    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    INACCURATE = "inaccurate"
    """The solver stopped near, not at, an optimum or a certificate of infeasibility (e.g.
    Clarabel's AlmostSolved, AlmostPrimalInfeasible): a failure to retry, never a plan nor a
    proof of infeasibility."""
    ITERATION_LIMIT = "iteration_limit"
    TIME_LIMIT = "time_limit"
    NUMERICAL_ERROR = "numerical_error"


@dataclasses.dataclass(frozen=True)
class ConicSolution:
    """What a backend returns."""

    status: ConicStatus
    """Shared status."""
    solver_status: str
    """The backend's own status string, for diagnostics."""
    x: np.ndarray | None
    """Primal solution, or the last iterate of a stalled solve (``None`` when infeasible,
    out of time, or not finite)."""
    iterations: int
    """Interior-point iterations."""
    solve_ms: float
    """Wall time inside the solver, ms."""


@functools.cache
def _psd_block(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(local rows, local columns, values, b) of an n×n PSD triangle's rows ``−diag(scale)``
    (off-diagonal entries scaled by √2), as ``_block`` lists them; built once per size."""
    scale = np.array([1.0 if i == j else SQRT2 for j in range(n) for i in range(j + 1)])
    M = -np.diag(scale)
    rr, cc = np.nonzero(M)
    out = (rr, cc, M[rr, cc], np.zeros(len(scale)))
    for a in out:
        a.setflags(write=False)
    return out


class ConicBuilder:
    """Accumulates variables, a quadratic cost and cone-constrained affine rows."""

    def __init__(self) -> None:
        self.n = 0
        self._P: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._q: list[tuple[np.ndarray, np.ndarray]] = []
        # per cone kind: list of (rows, cols, vals, b) with local row numbering
        self._zero: list = []
        self._nonneg: list = []
        self._soc: list = []  # (block, dim)
        self._psd: list = []  # (block, n)
        self._rows = {"zero": 0, "nonneg": 0}

    def add_vars(self, k: int) -> np.ndarray:
        idx = np.arange(self.n, self.n + k)
        self.n += k
        return idx

    def add_quadratic(self, idx: np.ndarray, Q: np.ndarray) -> None:
        """Add ``½ x[idx]ᵀ Q x[idx]`` to the cost (Q symmetric)."""
        Q = np.asarray(Q, float)
        rr, cc = np.nonzero(Q)  # explicit zeros would make the KKT factorisation dense
        idx = np.asarray(idx)
        self._P.append((idx[rr], idx[cc], Q[rr, cc]))

    def add_quadratic_diagonal(self, idx: np.ndarray, diag: np.ndarray) -> None:
        """Add ``½ Σ diag_k x[idx_k]²`` (what :meth:`add_quadratic` adds for a diagonal Q
        without zeros, without the dense matrix)."""
        idx = np.asarray(idx)
        self._P.append((idx, idx, np.asarray(diag, float)))

    def add_linear(self, idx: np.ndarray, q: np.ndarray) -> None:
        self._q.append((np.asarray(idx), np.asarray(q, float)))

    def _block(self, idx, M, b):
        M = np.atleast_2d(np.asarray(M, float))
        m = M.shape[0]
        rr, cc = np.nonzero(M)
        return (rr, np.asarray(idx)[cc], M[rr, cc], np.asarray(b, float).reshape(m)), m

    def add_eq(self, idx: np.ndarray, M: np.ndarray, b) -> None:
        """``M @ x[idx] = b``. All-zero rows (with b = 0) are dropped."""
        M = np.atleast_2d(np.asarray(M, float))
        b = np.broadcast_to(np.asarray(b, float), (M.shape[0],))
        nz = M != 0
        keep = nz.any(axis=1) | (b != 0)
        if keep.all():  # (the usual case: no copy of M, one mask for the rows and the entries)
            rr, cc = np.nonzero(nz)
            self._zero.append((rr, np.asarray(idx)[cc], M[rr, cc], np.array(b)))
            return
        if not keep.any():
            return
        blk, _ = self._block(idx, M[keep], b[keep])
        self._zero.append(blk)

    def add_eq_triplets(self, rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, b: np.ndarray) -> None:
        """A prebuilt block ``M x = b`` as triplets (local rows, builder columns, values),
        every row holding a nonzero."""
        self._zero.append((np.asarray(rows), np.asarray(cols), np.asarray(vals, float), np.asarray(b, float)))

    def add_le(self, idx: np.ndarray, M: np.ndarray, b) -> None:
        """``M @ x[idx] ≤ b``."""
        M = np.atleast_2d(np.asarray(M, float))
        b = np.broadcast_to(np.asarray(b, float), (M.shape[0],))
        blk, _ = self._block(idx, M, b)
        self._nonneg.append(blk)

    def add_le_triplets(self, rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, b: np.ndarray) -> None:
        """A prebuilt block ``M x ≤ b`` as triplets (local rows, builder columns, values)."""
        self._nonneg.append((np.asarray(rows), np.asarray(cols), np.asarray(vals, float), np.asarray(b, float)))

    def add_psd(self, idx: np.ndarray, n: int) -> None:
        """The variables ``idx`` (an n×n upper triangle, column by column) form a PSD matrix."""
        if n == 1:
            self.add_le(idx, -np.eye(1), np.zeros(1))
            return
        rr, cc, vals, b = _psd_block(n)
        self._psd.append(((rr, np.asarray(idx)[cc], vals, b), n))

    def add_soc(self, idx: np.ndarray, M: np.ndarray, b) -> None:
        """``b − M @ x[idx]`` lies in the second-order cone (first entry ≥ norm of the rest)."""
        M = np.atleast_2d(np.asarray(M, float))
        blk, m = self._block(idx, M, b)
        self._soc.append((blk, m))

    def add_template(self, template: ConicBuilder) -> np.ndarray:
        """Append ``template``'s variables, cost and equality / inequality rows, its columns
        shifted past this builder's variables (a memoised block built once, replayed per
        program); returns the new variables' indices. Cone blocks are not replayed."""
        if template._soc or template._psd:
            raise ValueError("a template holds no second-order or PSD blocks")
        off = self.n
        idx = self.add_vars(template.n)
        self._P.extend((r + off, c + off, v) for r, c, v in template._P)
        self._q.extend((i + off, v) for i, v in template._q)
        self._zero.extend((rr, cc + off, vv, b) for rr, cc, vv, b in template._zero)
        self._nonneg.extend((rr, cc + off, vv, b) for rr, cc, vv, b in template._nonneg)
        return idx

    # -- assembly -------------------------------------------------------------------------

    def assemble(self):
        """(P, q, A, b, cone list) with cones as (kind, dim) in row order."""
        n = self.n
        if self._P:
            r = np.concatenate([p[0] for p in self._P])
            c = np.concatenate([p[1] for p in self._P])
            v = np.concatenate([p[2] for p in self._P])
            upper = r <= c  # the upper triangle only (what sp.triu kept, without its round trip)
            P = _csc(r[upper], c[upper], v[upper], (n, n))
        else:
            P = sp.csc_matrix((n, n))
        q = np.zeros(n)
        for idx, vals in self._q:
            np.add.at(q, idx, vals)
        rows, cols, vals, bs, cones = [], [], [], [], []
        offset = 0

        def put(blocks, kind, dims=None):
            nonlocal offset
            total = 0
            for k, blk in enumerate(blocks):
                rr, cc, vv, b = blk
                rows.append(rr + offset)
                cols.append(cc)
                vals.append(vv)
                bs.append(b)
                offset += len(b)
                total += len(b)
                if dims is not None:
                    cones.append((kind, dims[k]))
            if dims is None and total:
                cones.append((kind, total))

        put(self._zero, "zero")
        put(self._nonneg, "nonneg")
        put([s[0] for s in self._soc], "soc", [s[1] for s in self._soc])
        put([s[0] for s in self._psd], "psd", [s[1] for s in self._psd])
        m = offset
        if vals:
            A = _csc(np.concatenate(rows), np.concatenate(cols), np.concatenate(vals), (m, n))
        else:
            A = sp.csc_matrix((m, n))
        b = np.concatenate(bs) if bs else np.zeros(0)
        return P, q, A, b, cones


def _csc(rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, shape: tuple[int, int]) -> sp.csc_matrix:
    """The CSC matrix of these triplets, as ``coo_matrix(...).tocsc()`` gives it (entries
    sorted by column, then row; explicit zeros kept), built with one sort instead of scipy's
    conversion chain; triplets with a repeated position go through scipy, which sums them."""
    order = np.lexsort((rows, cols))
    r, c = rows[order], cols[order]
    if len(r) > 1 and np.any((r[1:] == r[:-1]) & (c[1:] == c[:-1])):
        return sp.coo_matrix((vals, (rows, cols)), shape=shape).tocsc()
    if max(shape) >= np.iinfo(np.int32).max or len(r) >= np.iinfo(np.int32).max:
        return sp.coo_matrix((vals, (rows, cols)), shape=shape).tocsc()
    indptr = np.zeros(shape[1] + 1, np.int32)
    np.cumsum(np.bincount(c, minlength=shape[1]), out=indptr[1:])
    return sp.csc_matrix((np.asarray(vals, float)[order], r.astype(np.int32), indptr), shape=shape)


class ConicBackend(abc.ABC):
    """A solver for the assembled program."""

    name: str = ""

    @abc.abstractmethod
    def solve(self, builder: ConicBuilder, *, time_limit_s: float | None = None) -> ConicSolution:
        ...


_CLARABEL_STATUS = {
    "Solved": ConicStatus.OPTIMAL,
    "PrimalInfeasible": ConicStatus.INFEASIBLE,
    "DualInfeasible": ConicStatus.INFEASIBLE,
    "AlmostSolved": ConicStatus.INACCURATE,
    # an inaccurate certificate of infeasibility is no proof: retried like an inaccurate optimum
    "AlmostPrimalInfeasible": ConicStatus.INACCURATE,
    "AlmostDualInfeasible": ConicStatus.INACCURATE,
    "MaxIterations": ConicStatus.ITERATION_LIMIT,
    "MaxTime": ConicStatus.TIME_LIMIT,
    "NumericalError": ConicStatus.NUMERICAL_ERROR,
    "InsufficientProgress": ConicStatus.NUMERICAL_ERROR,
    "Unsolved": ConicStatus.NUMERICAL_ERROR,
}


def map_clarabel_status(status: str) -> ConicStatus:
    """Clarabel's status name → shared status (unknown names are numerical errors)."""
    return _CLARABEL_STATUS.get(status, ConicStatus.NUMERICAL_ERROR)


TOLERANCE = 1e-7
"""Clarabel's gap and feasibility tolerances. The programs are normalised (optimal cost and
unknowns O(1)), so 1e-7 is far below anything a plan can show, and the exact certification
runs afterwards anyway. 1e-8 left one solve in seven of the 11-waypoint benchmark stalled at
"AlmostSolved" (a retry with longer durations each time); 1e-7 rescues two thirds of them
at no cost to the others (measured on 105 programs). 1e-6 left fewer stalls (18 against 33
of 331 programs in the hostile test's ranges) but moved the guaranteed-acceleration optimum
by 1e-3 relative; stalls are recovered from instead (``_active_set.STALLED_STATUSES``)."""


class ClarabelBackend(ConicBackend):
    """Direct Clarabel: the assembled sparse matrices, no modelling layer."""

    name = "clarabel"

    def solve(self, builder: ConicBuilder, *, time_limit_s: float | None = None) -> ConicSolution:
        import clarabel

        P, q, A, b, cones = builder.assemble()
        cl_cones = []
        for kind, dim in cones:
            if kind == "zero":
                cl_cones.append(clarabel.ZeroConeT(dim))
            elif kind == "nonneg":
                cl_cones.append(clarabel.NonnegativeConeT(dim))
            elif kind == "soc":
                cl_cones.append(clarabel.SecondOrderConeT(dim))
            else:
                cl_cones.append(clarabel.PSDTriangleConeT(dim))
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.tol_gap_abs = TOLERANCE
        settings.tol_gap_rel = TOLERANCE
        settings.tol_feas = TOLERANCE
        settings.max_iter = 200
        if time_limit_s is not None:
            settings.time_limit = max(1e-3, float(time_limit_s))
        t0 = time.perf_counter()
        solver = clarabel.DefaultSolver(P, q, A, b, cl_cones, settings)
        sol = solver.solve()
        ms = (time.perf_counter() - t0) * 1e3
        name = str(sol.status).split(".")[-1]
        status = map_clarabel_status(name)
        # the last iterate of a stalled solve too: the planner may still certify it exactly
        x = np.asarray(sol.x) if status not in (ConicStatus.INFEASIBLE, ConicStatus.TIME_LIMIT) else None
        if x is not None and (x.shape != (builder.n,) or not np.all(np.isfinite(x))):
            x = None
        return ConicSolution(status, name, x, int(sol.iterations), ms)


_CVXPY_STATUS = {
    "optimal": ConicStatus.OPTIMAL,
    "optimal_inaccurate": ConicStatus.INACCURATE,
    "infeasible": ConicStatus.INFEASIBLE,
    "infeasible_inaccurate": ConicStatus.INACCURATE,
    "unbounded": ConicStatus.INFEASIBLE,
    "unbounded_inaccurate": ConicStatus.INACCURATE,
    "user_limit": ConicStatus.TIME_LIMIT,
    "solver_error": ConicStatus.NUMERICAL_ERROR,
}


class CvxpyBackend(ConicBackend):
    """The same program modelled in cvxpy and solved by Clarabel through cvxpy."""

    name = "cvxpy"

    def solve(self, builder: ConicBuilder, *, time_limit_s: float | None = None) -> ConicSolution:
        import cvxpy as cp

        P, q, A, b, cones = builder.assemble()
        n = builder.n
        x = cp.Variable(n)
        Pfull = (P + P.T - sp.diags(P.diagonal())).tocsc()
        cons = []
        row = 0
        for kind, dim in cones:
            nrow = dim * (dim + 1) // 2 if kind == "psd" else dim
            Ak, bk = A[row : row + nrow], b[row : row + nrow]
            s = bk - Ak @ x
            if kind == "zero":
                cons.append(s == 0)
            elif kind == "nonneg":
                cons.append(s >= 0)
            elif kind == "soc":
                cons.append(cp.SOC(s[0], s[1:]))
            else:
                entries = []
                k = 0
                mat = [[None] * dim for _ in range(dim)]
                for j in range(dim):
                    for i in range(j + 1):
                        e = s[k] if i == j else s[k] / SQRT2
                        mat[i][j] = e
                        mat[j][i] = e
                        k += 1
                entries = cp.bmat([[cp.reshape(mat[i][j], (1, 1), order="F") for j in range(dim)] for i in range(dim)])
                cons.append(entries >> 0)
            row += nrow
        obj = 0.5 * cp.quad_form(x, cp.psd_wrap(Pfull)) + q @ x
        prob = cp.Problem(cp.Minimize(obj), cons)
        t0 = time.perf_counter()
        try:
            prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-9, tol_gap_rel=1e-9, tol_feas=1e-9)
            name = str(prob.status)
        except cp.error.SolverError as exc:  # the solver raised: a numerical failure
            name = f"solver_error: {exc}"
        ms = (time.perf_counter() - t0) * 1e3
        status = _CVXPY_STATUS.get(name, ConicStatus.NUMERICAL_ERROR)
        xv = np.asarray(x.value) if status in (ConicStatus.OPTIMAL, ConicStatus.INACCURATE) and x.value is not None else None
        iters = 0
        try:
            iters = int(prob.solver_stats.num_iters or 0)
        except Exception:
            iters = 0
        return ConicSolution(status, name, xv, iters, ms)


BACKENDS: dict[str, ConicBackend] = {"clarabel": ClarabelBackend(), "cvxpy": CvxpyBackend()}
