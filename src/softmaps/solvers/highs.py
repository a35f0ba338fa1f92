"""Reference solver: the sparse LP/QP of :func:`softmaps.program.linear_form` on HiGHS.

Exact (simplex or interior point with crossover) for the LP (beta = 0); a QP (beta > 0) goes to
the Clarabel interior-point solver instead (see :mod:`.clarabel`). It scales poorly with the
number of patches, as the product structure of the two patch graphs makes its factorisations
fill in (``docs/performance.md``). It is the oracle the tests compare the other solvers
against.
"""
from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import time

import numpy as np
import scipy.sparse as sp

from ..program import LinearForm, Program, check_lambda, linear_form
from ..params import DEFAULT_TIME_LIMIT
from ..validate import check_choice, check_time_limit
from .result import SolverResult, Status, solver_error

METHODS = ("choose", "simplex", "ipm")
#: Why a QP asked of HiGHS comes back from Clarabel (``info["delegated"]``).
DELEGATED = ("a QP (beta > 0): solved by Clarabel's interior point, as HiGHS's active-set QP "
             "solver stalls on this program")


@contextlib.contextmanager
def _stdout_silenced():
    sys.stdout.flush()
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # captured or replaced stdout
        yield
        return
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


def _highs_model(form: LinearForm):
    import highspy

    M = sp.csc_matrix(form.M)
    lp = highspy.HighsLp()
    lp.num_col_ = M.shape[1]
    lp.num_row_ = M.shape[0]
    inf = highspy.kHighsInf
    lp.col_cost_ = form.c
    lp.col_lower_ = form.col_lower
    lp.col_upper_ = np.where(np.isinf(form.col_upper), inf, form.col_upper)
    lp.row_lower_ = np.where(np.isinf(form.row_lower), -inf, form.row_lower)
    lp.row_upper_ = np.where(np.isinf(form.row_upper), inf, form.row_upper)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = M.indptr.astype(np.int32)
    lp.a_matrix_.index_ = M.indices.astype(np.int32)
    lp.a_matrix_.value_ = M.data
    model = highspy.HighsModel()
    model.lp_ = lp
    nz = np.flatnonzero(form.q)
    if len(nz):
        hess = highspy.HighsHessian()
        hess.dim_ = M.shape[1]
        hess.format_ = highspy.HessianFormat.kTriangular
        start = np.searchsorted(nz, np.arange(M.shape[1] + 1)).astype(np.int32)
        hess.start_ = start
        hess.index_ = nz.astype(np.int32)
        hess.value_ = form.q[nz]
        model.hessian_ = hess
    return model


def solve_highs(
    program: Program,
    lam: float | None = None,
    *,
    time_limit: float = DEFAULT_TIME_LIMIT,
    method: str = "choose",
    verbose: bool = False,
) -> SolverResult:
    """Solve the automatic (``lam=None``) or fixed-lambda program exactly with HiGHS.

    Parameters
    ----------
    program : Program
        The instance: ``phi`` ``(N1, N2)``, the two patch graphs, ``beta``.
    lam : float or None
        Continuity weight; None for the automatic-lambda program of Appendix A.
    time_limit : float
        Seconds; running out is a :class:`SolverError` (HiGHS gives no usable bound then).
    method : {"choose", "simplex", "ipm"}
        HiGHS LP algorithm (QPs always use HiGHS's QP solver).
    verbose : bool
        Print HiGHS's log.

    Returns
    -------
    SolverResult
        ``A`` ``(N1, N2)`` (automatic form: ``min A = 0``; fixed form: a probability
        matrix), ``status`` ``OPTIMAL``, ``gap`` 0; ``info`` with ``build_seconds``,
        ``method``, ``n_variables``, ``n_rows`` and ``y`` (fixed form: the budget variable).
        For ``beta > 0`` the result of :func:`~softmaps.solvers.clarabel.solve_clarabel`,
        with ``info["requested"]`` and ``info["delegated"]`` saying so.

    Raises
    ------
    ParameterError
        A bad ``lam``, ``time_limit`` or ``method``.
    SolverError
        Not optimal: time limit, infeasible, unbounded, numerical trouble (its ``status``
        says which).
    """
    import highspy

    check_choice("HiGHS method", method, METHODS)
    if lam is not None:
        lam = check_lambda(lam)
    time_limit = check_time_limit(time_limit)
    if program.beta > 0 and np.std(program.phi) > 0:
        # HiGHS's active-set QP stalls on this program: solve the QP by interior point, and
        # say so in the result
        from .clarabel import solve_clarabel

        res = solve_clarabel(program, lam, time_limit=time_limit, verbose=verbose)
        return dataclasses.replace(res, info=dict(res.info, requested="highs",
                                                  delegated=DELEGATED))
    t0 = time.perf_counter()
    form = linear_form(program, lam)
    with _stdout_silenced():  # HiGHS prints a banner from its C++ constructor
        h = highspy.Highs()
    h.setOptionValue("output_flag", bool(verbose))
    h.setOptionValue("time_limit", float(time_limit))
    h.setOptionValue("solver", method)
    h.setOptionValue("random_seed", 0)
    h.setOptionValue("threads", 1)
    h.passModel(_highs_model(form))
    t_build = time.perf_counter() - t0
    h.run()
    status = h.getModelStatus()
    seconds = time.perf_counter() - t0
    if status == highspy.HighsModelStatus.kTimeLimit:
        raise solver_error(
            f"HiGHS reached its time limit ({time_limit:g} s) before optimality; use fewer "
            "patches or a larger time limit", Status.TIME_LIMIT)
    if status == highspy.HighsModelStatus.kInfeasible:
        raise solver_error("HiGHS found the program infeasible", Status.INFEASIBLE)
    if status != highspy.HighsModelStatus.kOptimal:
        raise solver_error(f"HiGHS did not solve the program: {h.modelStatusToString(status)}",
                           Status.NUMERICAL_ERROR)
    v = np.asarray(h.getSolution().col_value)
    if not np.all(np.isfinite(v)):
        raise solver_error("HiGHS returned non-finite values", Status.NUMERICAL_ERROR)
    N1, N2 = program.shape
    A = v[form.a].reshape(N1, N2).copy()
    info = h.getInfo()
    iters = int(info.simplex_iteration_count + info.ipm_iteration_count + info.qp_iteration_count)
    if lam is None:
        # The automatic form is invariant to A + t * ones: take the sharpest member (min 0).
        A -= A.min()
    else:
        A = np.maximum(A, 0.0)
        A /= A.sum()
    return SolverResult(A=A, objective=float(info.objective_function_value),
                        status=Status.OPTIMAL, gap=0.0, seconds=seconds, iterations=iters, solver="highs",
                        info=dict(build_seconds=t_build, method=method,
                                  n_variables=form.M.shape[1], n_rows=form.M.shape[0],
                                  y=None if form.y is None else float(v[form.y])))
