"""Levenberg-Marquardt for calibration problems, with the pose blocks eliminated.

A calibration's unknowns are a few *global* parameters (intrinsics, the board's shape) and one
6-vector pose per view, and a view's residuals touch only the globals and its own pose. The
normal equations then have an arrow shape::

    [ U    W_1  ...  W_V ] [dg ]   [-g_g ]
    [ W_1' V_1           ] [dp1] = [-g_1 ]
    [ ...       ...      ] [...]   [ ... ]
    [ W_V'           V_V ] [dpV]   [-g_V ]

with ``U = Jg'Jg`` (globals), ``V_v = Jp_v'Jp_v`` (6x6) and ``W_v = Jg_v'Jp_v``. Eliminating
the poses (the Schur complement) leaves the small system
``(U - sum W_v V_v^-1 W_v') dg = -g_g + sum W_v V_v^-1 g_v``, and each pose step follows from
its own 6x6 block: ``dp_v = -V_v^-1 (g_v + W_v' dg)``. A step costs O(views) small products
where a dense solve of the whole Jacobian costs O(m n^2) (an SVD of 5400 x 171 per step for
27 views of 100 circles).

The damping is Marquardt's (``A + mu diag(A)``, so the step does not depend on the
parameters' units) with Nielsen's update of ``mu``. A step is kept only where it lowers the
cost; the iteration stops when a kept step changes the cost by less than ``ftol`` of it, or
moves no parameter by more than ``xtol`` of its scale. Every product is of small dense
blocks whose result does not depend on the order a BLAS kernel sums in beyond rounding, and
the problem is well posed (see the priors of :mod:`.mono`), so the optimum is the same on
any CPU to far below a micro-pixel.

Gaussian priors on globals (``prior_rows``) enter as extra residual rows
``(x_i - c_i) / sigma_i``.

>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> a = rng.normal(size=(40, 2)); b = rng.normal(size=(40, 6))
>>> def evaluate(x, jac):  # one global pair and two 6-blocks, linear: r = A x - y
...     A = np.zeros((80, 14)); A[:, :2] = np.vstack([a, a]); A[:40, 2:8] = b; A[40:, 8:] = b
...     r = A @ x - np.arange(80.0)
...     return (r, A[:, :2], np.vstack([A[:40, 2:8], A[40:, 8:]])) if jac else r
>>> sol = levenberg_marquardt(evaluate, np.zeros(14), 2, np.array([0, 40, 80]))
>>> A = np.zeros((80, 14)); A[:, :2] = np.vstack([a, a]); A[:40, 2:8] = b; A[40:, 8:] = b
>>> bool(np.allclose(sol.x, np.linalg.lstsq(A, np.arange(80.0), rcond=None)[0]))
True
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: Size of a pose block (a rotation vector and a translation).
BLOCK = 6
#: The first damping, relative to the curvature's diagonal: nearly a Gauss-Newton step, since
#: calibrations start near their optimum (a closed form, or a fit of nearby views); a step
#: that does not lower the cost doubles it, and on.
MU_START = 1e-8


@dataclass(frozen=True)
class Solution:
    """Result of :func:`levenberg_marquardt`.

    Attributes
    ----------
    x : the parameters at the optimum
    residuals : the residuals there (data rows, then prior rows)
    cost : half the sum of squared residuals
    iterations : steps tried
    converged : whether a stopping test was met within the steps allowed
    """

    x: np.ndarray
    residuals: np.ndarray
    cost: float
    iterations: int
    converged: bool


def _blocks(Jg: np.ndarray, Jp: np.ndarray, r: np.ndarray, rows: np.ndarray):
    """U, the per-block V and W, and the gradients of the arrow-shaped normal equations."""
    U = Jg.T @ Jg
    gg = Jg.T @ r
    nb = len(rows) - 1
    V = np.empty((nb, BLOCK, BLOCK))
    W = np.empty((nb, Jg.shape[1], BLOCK))
    gp = np.empty((nb, BLOCK))
    for v in range(nb):
        s = slice(rows[v], rows[v + 1])
        V[v] = Jp[s].T @ Jp[s]
        W[v] = Jg[s].T @ Jp[s]
        gp[v] = Jp[s].T @ r[s]
    return U, V, W, gg, gp


def _solve_damped(U, V, W, gg, gp, dU, dV, mu):
    """The Marquardt step for damping ``mu`` by the Schur complement (None where singular)."""
    try:
        Vi = np.linalg.inv(V + mu * dV[:, :, None] * np.eye(BLOCK))
        WVi = W @ Vi  # (nb, ng, 6)
        S = U + mu * np.diag(dU) - np.einsum("bij,bkj->ik", WVi, W)
        b = -gg + np.einsum("bij,bj->i", WVi, gp)
        dg = np.linalg.solve(S, b) if len(b) else np.zeros(0)
    except np.linalg.LinAlgError:
        return None
    dp = -np.einsum("bij,bj->bi", Vi, gp + np.einsum("bij,i->bj", W, dg))
    return dg, dp


def levenberg_marquardt(evaluate: Callable, x0: np.ndarray, n_global: int, rows: np.ndarray,
                        prior_rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                        max_iterations: int = 200, ftol: float = 1e-12,
                        xtol: float = 1e-10) -> Solution:
    """Minimise the sum of squared residuals of a calibration problem.

    Parameters
    ----------
    evaluate : ``evaluate(x, jacobians)`` returns the data residuals ``r`` (m,), and with
        ``jacobians`` also ``(r, Jg, Jp)``: ``Jg`` (m, n_global) and ``Jp`` (m, 6), the rows
        of block v being ``rows[v]:rows[v + 1]`` and its parameters
        ``x[n_global + 6 v : n_global + 6 v + 6]``
    x0 : starting parameters (globals first, then the blocks)
    n_global : number of global parameters (the blocks' parameters follow them)
    rows : (B + 1,) the first data row of each block, and m
    prior_rows : optional ``(index, center, sigma)`` of Gaussian priors on globals
    max_iterations, ftol, xtol : stopping (see the module's description)
    """
    x = np.array(x0, float)
    if prior_rows is not None:
        p_idx = np.asarray(prior_rows[0], int)
        p_mid = np.asarray(prior_rows[1], float)
        p_w = 1.0 / np.asarray(prior_rows[2], float)
    else:
        p_idx, p_mid, p_w = np.zeros(0, int), np.zeros(0), np.zeros(0)

    def prior_res(x):
        return (x[p_idx] - p_mid) * p_w

    def total(r, x):
        q = prior_res(x)
        return 0.5 * float(r @ r + q @ q)

    r, Jg, Jp = evaluate(x, True)
    cost = total(r, x)
    mu, nu = None, 2.0
    converged = False
    it = 0
    while it < max_iterations:
        U, V, W, gg, gp = _blocks(Jg, Jp, r, rows)
        if len(p_idx):
            U[p_idx, p_idx] += p_w**2
            gg[p_idx] += p_w * prior_res(x)
        dU = np.maximum(np.diag(U).copy(), 1e-300)
        dV = np.maximum(np.einsum("bii->bi", V), 1e-300)
        if mu is None:
            mu = MU_START
        gnorm = max(float(np.abs(gg).max(initial=0.0)), float(np.abs(gp).max(initial=0.0)))
        if gnorm == 0.0:
            converged = True
            break
        while it < max_iterations:
            it += 1
            step = _solve_damped(U, V, W, gg, gp, dU, dV, mu)
            if step is None or not (np.all(np.isfinite(step[0])) and
                                    np.all(np.isfinite(step[1]))):
                mu *= nu
                nu *= 2.0
                continue
            dg, dp = step
            dx = np.concatenate([dg, dp.ravel()])
            x_new = x + dx
            r_new = evaluate(x_new, False)
            cost_new = total(r_new, x_new) if np.all(np.isfinite(r_new)) else np.inf
            # the decrease the damped quadratic model predicts: -g'dx - dx'A dx / 2
            g = np.concatenate([gg, gp.ravel()])
            d_all = np.concatenate([dU, dV.ravel()])
            predicted = 0.5 * float(dx @ (mu * d_all * dx - g))
            gain = (cost - cost_new) / predicted if predicted > 0 else -1.0
            # a step is small when it moves every parameter by little against the
            # curvature's own scale of that parameter
            small = float(np.max(np.abs(dx) * np.sqrt(d_all))) <= \
                xtol * (np.sqrt(2.0 * cost) + xtol)
            if gain > 0:
                drop = cost - cost_new
                x, cost = x_new, cost_new
                mu *= max(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
                nu = 2.0
                r, Jg, Jp = evaluate(x, True)
                if drop <= ftol * cost or small:
                    converged = True
                break
            if small:
                converged = True
                break
            mu *= nu
            nu *= 2.0
        if converged:
            break
    return Solution(x, np.concatenate([r, prior_res(x)]), cost, it, converged)
