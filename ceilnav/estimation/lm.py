"""One Levenberg-Marquardt driver for every robust least-squares solve of calib and survey.

Minimises a cost ``F(x)`` (ceilnav.estimation.robust: ``sum rho(|r_k|) + 1/2 sum |e|^2``) over a
state ``x`` of any form. Per iteration the caller's ``linearize(x)`` gives the normal equations
of iteratively reweighted least squares, ``H = J^T W J`` and ``g = J^T W r``, in whatever form
the linear-solver part takes (a ``NormalEquations``); the part solves the damped system

    (H + lambda D) dx = -g,        D = diag(H) (Marquardt's scaling, floored by the part)

(ceilnav.estimation.linear: QDLDL on a fixed pattern, banded Cholesky with a Schur complement,
sparse LU with a Schur complement). ``retract(x, dx)`` moves the state (angles wrapped). A step
is kept when it is finite, passes ``accept(x_new)`` (e.g. every depth > 0), optionally is a
descent direction (``g . dx < 0``), and lowers F; otherwise lambda grows and the step is
retried, at most ``damping.tries`` times. After a kept step lambda shrinks.

Damping schedules (``Damping``), each caller's own:

- Gauss-Newton first (``Damping.gauss_newton_first(1e-6)``, the survey's bundle adjustment):
  lambda = 0; a failed step is retried with lambda = ``first``, then tenfold; a kept step divides
  lambda by ten, back to none below ``first``.
- Damped throughout (``Damping(initial=1e-4, floor=1e-9)``, `calib ceiling`): tenfold up on a
  failure, tenfold down on a success, never below ``floor``.

Stops (``LMResult.stop_reason``): ``REL_TOL`` (the relative decrease of F in a kept step below
``rel_tol``), ``STEP_TOL`` (the largest |dx| of a kept step below ``step_tol``), both
``converged``; ``DAMPING_GAVE_UP`` (no try lowered F: at machine precision, or stuck) and
``MAX_ITERATIONS``, both not converged.

Example (linear least squares: the optimum is numpy's lstsq):
    >>> import numpy as np
    >>> A = np.array([[2.0, 0.0], [1.0, 3.0], [0.0, 1.0]]); y = np.array([2.1, 6.9, 2.2])
    >>> cost = lambda x: 0.5 * float(np.sum((A @ x - y) ** 2))
    >>> lin = lambda x: NormalEquations(A.T @ A, A.T @ (A @ x - y))
    >>> res = minimize(np.zeros(2), cost, lin, DenseSolver(), lambda x, dx: x + dx,
    ...                Damping(initial=1e-4, floor=1e-9), rel_tol=1e-12)
    >>> bool(np.allclose(res.x, np.linalg.lstsq(A, y)[0])), res.converged, res.stop_reason
    (True, True, 'rel_tol')
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

REL_TOL = "rel_tol"  # the relative cost decrease fell below rel_tol: converged
STEP_TOL = "step_tol"  # the largest step fell below step_tol: converged
DAMPING_GAVE_UP = "damping_gave_up"  # no damped step lowered the cost: not converged
MAX_ITERATIONS = "max_iterations"  # the iteration limit came first: not converged
CONVERGED = (REL_TOL, STEP_TOL)


class SolveFailed(ArithmeticError):
    """A linear-solver part could not solve the damped system (not positive definite)."""


@dataclass(frozen=True)
class Damping:
    """The damping schedule: lambda's start, its growth on a failed step, its shrinking after a
    kept one.

    initial: lambda of the first try (0: Gauss-Newton). first > 0: a failed step with
    lambda < first is retried with lambda = first, and a kept step with lambda < factor * first
    returns to lambda = 0 (Gauss-Newton). first = 0: lambda * factor up, max(lambda / factor,
    floor) down. tries: steps tried per iteration before the damping gives up.
    """

    initial: float
    first: float = 0.0
    factor: float = 10.0
    floor: float = 0.0
    tries: int = 12

    @classmethod
    def gauss_newton_first(cls, first: float) -> "Damping":
        return cls(initial=0.0, first=first)

    def more(self, lam: float) -> float:
        """lambda after a failed try."""
        return self.first if lam < self.first else self.factor * lam

    def less(self, lam: float) -> float:
        """lambda after a kept step."""
        if self.first > 0.0:
            return lam / self.factor if lam >= self.factor * self.first else 0.0
        return max(lam / self.factor, self.floor)


@dataclass
class NormalEquations:
    """H (in the linear-solver part's form) and g = J^T W r (n,) at one linearisation point.

    cost: F at that point when the linearisation computes it (then it replaces the value of
    ``cost(x)``; None: keep that value).
    """

    H: Any
    g: np.ndarray
    cost: float | None = None


@dataclass
class LMResult:
    x: Any  # the final state
    cost: float  # F(x)
    iterations: int  # linearisations (the last one may have found no better step)
    accepted: int  # kept steps
    stop_reason: str  # REL_TOL, STEP_TOL, DAMPING_GAVE_UP or MAX_ITERATIONS
    history: list = field(default_factory=list)  # F at the start and after each kept step
    lam: float = 0.0  # the damping at the end

    @property
    def converged(self) -> bool:
        """True when a tolerance was met (not when the damping gave up or the limit came)."""
        return self.stop_reason in CONVERGED


class DenseSolver:
    """The linear-solver part for a small dense H (n, n): Cholesky of H + lambda diag(H)."""

    def prepare(self, H):
        H = np.asarray(H, float)
        d = np.diag(H).copy()
        d = np.where(d > 0, d, 1.0)

        def solve(lam, g):
            try:
                L = np.linalg.cholesky(H + np.diag(lam * d))
            except np.linalg.LinAlgError as e:
                raise SolveFailed(str(e)) from None
            return -np.linalg.solve(L.T, np.linalg.solve(L, g))

        return solve


def minimize(x0, cost: Callable, linearize: Callable, solver, retract: Callable,
             damping: Damping, max_iterations: int = 50, rel_tol: float = 1e-10,
             step_tol: float = 0.0, accept: Callable | None = None, descent: bool = False,
             progress: Callable | None = None, cost0: float | None = None) -> LMResult:
    """Levenberg-Marquardt from x0 (see the module doc).

    cost(x) -> F; linearize(x) -> NormalEquations; solver.prepare(H) -> solve(lam, g) -> dx
    (raises SolveFailed); retract(x, dx) -> x'; accept(x') -> bool; descent: also require
    g . dx < 0; progress(iteration, F) after each kept step; cost0: F(x0) when known.
    """
    x = x0
    c = cost0
    history = []
    lam = damping.initial
    reason = MAX_ITERATIONS
    it = accepted = 0
    for it in range(1, max_iterations + 1):
        ne = linearize(x)
        if ne.cost is not None:
            c = ne.cost
        elif c is None:
            c = cost(x)
        if not history:
            history.append(c)
        solve = solver.prepare(ne.H)
        kept = False
        for _ in range(damping.tries):
            try:
                dx = solve(lam, ne.g)
            except SolveFailed:
                dx = None
            # a singular or indefinite H (a direction nothing observes, undamped) gives no
            # descent direction: damp
            if dx is None or not np.all(np.isfinite(dx)) or (descent and ne.g @ dx >= 0.0):
                lam = damping.more(lam)
                continue
            x_new = retract(x, dx)
            if accept is not None and not accept(x_new):
                lam = damping.more(lam)
                continue
            c_new = cost(x_new)
            if c_new < c:
                kept = True
                break
            lam = damping.more(lam)
        if not kept:
            reason = DAMPING_GAVE_UP
            break
        rel = (c - c_new) / max(c, 1e-300)
        x, c = x_new, c_new
        accepted += 1
        history.append(c)
        lam = damping.less(lam)
        if progress:
            progress(it, c)
        if rel < rel_tol:
            reason = REL_TOL
            break
        if step_tol > 0.0 and len(dx) and np.abs(dx).max() < step_tol:
            reason = STEP_TOL
            break
    if c is None:
        c = cost(x)
        history.append(c)
    return LMResult(x, c, it, accepted, reason, history, lam)
