"""Interior-point solver for the QP form (beta > 0): the sparse program on Clarabel.

HiGHS's QP solver is an active-set method and stalls on this program, so the reference
backend hands QPs to Clarabel, an interior-point conic solver, with the same sparse matrices
as the LP.
"""
from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from ..errors import SolverError
from ..program import Program, check_lambda, linear_form
from ..params import DEFAULT_TIME_LIMIT
from ..validate import check_positive, check_threads, check_time_limit
from .result import SolverResult, Status, solver_error


def solve_clarabel(
    program: Program,
    lam: float | None = None,
    *,
    time_limit: float = DEFAULT_TIME_LIMIT,
    tol: float = 1e-9,
    verbose: bool = False,
    n_threads: int | None = None,
) -> SolverResult:
    """Solve the automatic (``lam=None``) or fixed-lambda program with Clarabel.

    Parameters
    ----------
    program : Program
        The instance: ``phi`` ``(N1, N2)``, the two patch graphs, ``beta``.
    lam : float or None
        Continuity weight; None for the automatic-lambda program of Appendix A.
    time_limit : float
        Seconds; running out is a :class:`~softmaps.errors.SolverError`.
    tol : float
        Clarabel's absolute and relative gap and feasibility tolerances.
    verbose : bool
        Print Clarabel's log.
    n_threads : int or None
        Threads of Clarabel's factorisation (its ``max_threads``); None: Clarabel's default
        (every core). On a machine with few cores one thread can be faster
        (``docs/performance.md``).

    Returns
    -------
    SolverResult
        ``A`` ``(N1, N2)`` (automatic form: ``min A = 0``; fixed form: a probability
        matrix), ``status`` ``OPTIMAL`` or ``INACCURATE`` (Clarabel's ``AlmostSolved``),
        ``gap`` None; ``info`` with ``n_variables``, ``clarabel_status`` and ``y`` (fixed
        form: the budget variable).

    Raises
    ------
    ParameterError
        A bad ``lam``, ``time_limit``, ``tol`` or ``n_threads``.
    SolverError
        Time limit, infeasibility or numerical failure (its ``status`` says which).
    """
    import clarabel

    if lam is not None:
        lam = check_lambda(lam)
    time_limit = check_time_limit(time_limit)
    tol = check_positive("tol", tol)
    n_threads = check_threads(n_threads)
    t0 = time.perf_counter()
    f = linear_form(program, lam)
    n = f.M.shape[1]
    M = f.M.tocsr()
    eq = np.isfinite(f.row_lower) & (f.row_lower == f.row_upper)
    up = ~eq & np.isfinite(f.row_upper)
    lo = ~eq & np.isfinite(f.row_lower)
    # Clarabel's form: A x + s = b with s in cones; here s = 0 (equalities) or s >= 0.
    A = sp.vstack([M[eq], M[up], -M[lo], -sp.identity(n)], format="csc")
    b = np.concatenate([f.row_upper[eq], f.row_upper[up], -f.row_lower[lo], -f.col_lower])
    cones = [clarabel.ZeroConeT(int(eq.sum())),
             clarabel.NonnegativeConeT(int(up.sum() + lo.sum()) + n)]
    st = clarabel.DefaultSettings()
    st.verbose = bool(verbose)
    st.time_limit = float(time_limit)
    st.tol_gap_abs = tol
    st.tol_gap_rel = tol
    st.tol_feas = tol
    st.max_threads = 0 if n_threads is None else int(n_threads)   # (0: Clarabel's default)
    solver = clarabel.DefaultSolver(sp.diags(f.q).tocsc(), f.c, A, b, cones, st)
    sol = solver.solve()
    seconds = time.perf_counter() - t0
    status = str(sol.status)
    if "MaxTime" in status:
        raise solver_error(
            f"Clarabel reached its time limit ({time_limit:g} s); use fewer patches or more time",
            Status.TIME_LIMIT)
    if "Infeasible" in status:
        raise solver_error(f"Clarabel found the program infeasible: {status}", Status.INFEASIBLE)
    if status not in ("Solved", "AlmostSolved"):
        raise solver_error(f"Clarabel did not solve the program: {status}",
                           Status.NUMERICAL_ERROR)
    x = np.asarray(sol.x)
    if not np.all(np.isfinite(x)):
        raise solver_error("Clarabel returned non-finite values", Status.NUMERICAL_ERROR)
    N1, N2 = program.shape
    Amat = np.maximum(x[f.a].reshape(N1, N2), 0.0)
    if lam is None:
        Amat -= Amat.min()
    else:
        Amat /= Amat.sum()
    # AlmostSolved: converged to Clarabel's reduced accuracy only
    return SolverResult(A=Amat, objective=float(sol.obj_val),
                        status=Status.OPTIMAL if status == "Solved" else Status.INACCURATE,
                        gap=None, seconds=seconds, iterations=int(sol.iterations),
                        solver="clarabel",
                        info=dict(n_variables=n, clarabel_status=status,
                                  y=None if f.y is None else float(x[f.y])))
