"""Levenberg-Marquardt with robust (IRLS) weights, for problems that give residuals and Jacobians.

A problem's `evaluate(x, jacobian)` returns residuals r (m,), the Jacobian (m, n) or None, and
`groups` (m,): rows with the same group id >= 0 form one robustified residual (e.g. the 3 rows of
one point correspondence); rows with group -1 (priors, limits) stay quadratic. The energy is

    E(x) = sum_g rho(|r_g|) + sum_{prior rows} r^2,

rho(s) = s^2 without a robust kernel; Huber: s^2 for s <= c, 2 c s - c^2 beyond; Geman-McClure:
c^2 s^2 / (c^2 + s^2). Each iteration fixes the IRLS weights rho'(s) / (2 s) at the current x and
solves the damped normal equations (J^T W J + mu diag(J^T W J)) dx = -J^T W r; a step is taken only
if it lowers the true (robust) energy, otherwise the damping grows.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Evaluation:
    """r (m,), J (m, n) or None, groups (m,); blocks: an optional problem-specific form of the
    Jacobian (with J None) that only the problem's own `normal_equations` reads."""

    r: np.ndarray
    J: np.ndarray | None
    groups: np.ndarray
    blocks: tuple | None = None


@dataclass(frozen=True)
class SolverOptions:
    """robust: "none", "huber" or "geman-mcclure"; robust_scale c in the residuals' units (metres
    for the point and normal terms); rel_tol: stop when an accepted step lowers the energy by less
    than this fraction; max_iterations: accepted steps; max_rejections: rejected trial steps in a
    row (each raises the damping tenfold) before giving up."""

    max_iterations: int = 50
    max_rejections: int = 12
    rel_tol: float = 1e-8
    abs_tol: float = 1e-28
    robust: str = "none"
    robust_scale: float = 0.02
    damping: float = 1e-4
    max_damping: float = 1e12


@dataclass
class SolverResult:
    """x: the solution; energies: E after each accepted step (first entry: at x0); iterations:
    accepted steps; reason: why it stopped; seconds: wall time."""

    x: np.ndarray
    energies: list = field(default_factory=list)
    iterations: int = 0
    reason: str = ""
    seconds: float = 0.0

    @property
    def energy(self) -> float:
        return self.energies[-1]


def robust_rho_and_weight(s: np.ndarray, kind: str, c: float) -> tuple[np.ndarray, np.ndarray]:
    """rho(s) and the IRLS weight rho'(s) / (2 s) for residual norms s >= 0."""
    if kind == "none":
        return s * s, np.ones_like(s)
    if kind == "huber":
        inside = s <= c
        rho = np.where(inside, s * s, 2 * c * s - c * c)
        w = np.where(inside, 1.0, c / np.maximum(s, 1e-300))
        return rho, w
    if kind == "geman-mcclure":
        d = c * c + s * s
        return c * c * s * s / d, (c * c / d) ** 2
    raise ValueError(f"unknown robust kernel {kind!r} (none, huber, geman-mcclure)")


def _energy_and_weights(ev: Evaluation, options: SolverOptions) -> tuple[float, np.ndarray]:
    """Robust energy and per-row IRLS weights (m,)."""
    r, g = ev.r, ev.groups
    prior = g < 0
    weights = np.ones_like(r)
    energy = float(np.sum(r[prior] ** 2))
    if np.any(~prior):
        gid = g[~prior]
        n_groups = int(gid.max()) + 1
        s = np.sqrt(np.bincount(gid, weights=r[~prior] ** 2, minlength=n_groups))
        rho, w = robust_rho_and_weight(s, options.robust, options.robust_scale)
        energy += float(rho.sum())
        weights[~prior] = w[gid]
    return energy, weights


def levenberg_marquardt(problem, x0: np.ndarray, options: SolverOptions = SolverOptions(),
                        callback=None) -> SolverResult:
    """Minimise the problem's robust energy from x0; `callback(iteration, x, energy)` may return
    True to stop early (reason "cancelled")."""
    t0 = time.perf_counter()
    # A problem may form J^T W J and J^T W r itself from an evaluation and the row weights,
    # e.g. using the sparsity of its Jacobian: problem.normal_equations(ev, w) -> (H, grad).
    normal_equations = getattr(problem, "normal_equations", None)
    x = np.asarray(x0, dtype=np.float64).copy()
    ev = problem.evaluate(x, jacobian=True)
    energy, w = _energy_and_weights(ev, options)
    result = SolverResult(x=x, energies=[energy])
    mu = options.damping
    it = 0
    rejected = 0
    H = grad = None          # the normal equations at x: kept while trial steps are rejected
    while True:
        if energy <= options.abs_tol:
            result.reason = "converged: energy is zero"
            break
        if it >= options.max_iterations:
            result.reason = f"stopped: {options.max_iterations} iterations"
            break
        it += 1
        if H is None:
            if ev.J is None and ev.blocks is None:   # x came from a trial point: its Jacobian now
                ev = problem.evaluate(x, jacobian=True)
            if normal_equations is not None:
                H, grad = normal_equations(ev, w)
            else:
                if np.all(w == 1.0):
                    Js, rs = ev.J, ev.r
                else:
                    sw = np.sqrt(w)
                    Js, rs = ev.J * sw[:, None], ev.r * sw
                H = Js.T @ Js            # numpy recognises A.T @ A and does half the work (syrk)
                grad = Js.T @ rs
        diag = np.diag(H).copy()
        diag[diag <= 0] = 1.0
        try:
            step = np.linalg.solve(H + mu * np.diag(diag), -grad)
        except np.linalg.LinAlgError:
            mu *= 10
            continue
        x_new = x + step
        # A trial point gets residuals only: its Jacobian is needed only if the step is accepted
        # and the solver goes on (a rejected trial, the last iteration and a converged one need
        # none); the residuals are a small part of an evaluation's cost.
        ev_new = problem.evaluate(x_new, jacobian=False)
        energy_new, w_new = _energy_and_weights(ev_new, options)
        if np.isfinite(energy_new) and energy_new < energy:
            decrease = (energy - energy_new) / max(energy, 1e-300)
            x, ev, energy, w = x_new, ev_new, energy_new, w_new
            H = grad = None
            result.energies.append(energy)
            mu = max(mu / 3.0, 1e-12)
            rejected = 0
            if callback is not None and callback(it, x, energy):
                result.reason = "cancelled"
                break
            if decrease < options.rel_tol:
                result.reason = f"converged: relative energy decrease {decrease:.1e} < {options.rel_tol:.0e}"
                break
        else:
            it -= 1                      # a rejected trial is not an iteration
            mu *= 10.0
            rejected += 1
            if mu > options.max_damping or rejected > options.max_rejections:
                result.reason = "converged: no step lowers the energy (damping limit)"
                break
    result.x = x
    result.iterations = it
    result.seconds = time.perf_counter() - t0
    return result
