"""Stability of the formation controller: the paper's conditions and the exact test.

Per non-zero Laplacian eigenvalue lambda, each axis' disagreement mode evolves by (9)

    M(lambda) = [[1, sigma], [-sigma lambda k1, 1 - sigma lambda k2]]

whose eigenvalues solve z^2 - (2 - sigma lambda k2) z + (1 - sigma lambda k2 + sigma^2 lambda k1) = 0.
The formation is reached from every start exactly when the graph is connected and the spectral
radius max over non-zero lambda of rho(M(lambda)) is below 1; the error then shrinks like
radius^t. Theorem III.1's ``sigma k1 < k2 < 4 k1 / lambda_N`` (0 < k1, k2 < 1) is sufficient
only; Theorem III.2 uses lambda_m >= rho(L_j) of every switching graph instead of lambda_N.

``model="commanded"`` analyses the loop a real vehicle closes instead: it flies the commanded
velocity over the period, x(t+1) = x(t) + sigma v(t+1), so

    M(lambda) = [[1 - sigma^2 lambda k1, sigma - sigma^2 lambda k2], [-sigma lambda k1, 1 - sigma lambda k2]]

with z^2 - (2 - sigma lambda k2 - sigma^2 lambda k1) z + (1 - sigma lambda k2) = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from agent.maths.errors import ParameterError
from agent.maths.topology import connected_components, is_connected, laplacian, validate_adjacency

ZERO_EIG_TOL = 1e-9


def laplacian_spectrum(w) -> np.ndarray:
    """Eigenvalues of L = D - W in ascending order (the zero ones set to exactly 0)."""
    eig = np.linalg.eigvalsh(laplacian(w))
    return np.where(np.abs(eig) < ZERO_EIG_TOL, 0.0, eig)


def lemma_iii2_bound(w) -> float:
    """Lemma III.2: lambda_N <= max_i (d_i + sqrt(d_i m_i)), m_i the mean degree of i's
    neighbours (isolated nodes contribute 0)."""
    adj = (np.asarray(w) > 0).astype(float)
    deg = adj.sum(axis=1)
    m = np.divide(adj @ deg, deg, out=np.zeros_like(deg), where=deg > 0)
    return float(np.max(deg + np.sqrt(deg * m))) if len(deg) else 0.0


def paper_condition(sigma: float, k1: float, k2: float, lambda_max: float) -> bool:
    """Theorem III.1 (lambda_max = lambda_N) / III.2 (lambda_max = lambda_m)."""
    if not (0 < k1 < 1 and 0 < k2 < 1):
        return False
    return bool(sigma * k1 < k2 < (4 * k1 / lambda_max if lambda_max > 0 else math.inf))


MODELS = ("paper", "commanded")


def _check_model(model: str) -> None:
    if model not in MODELS:
        raise ParameterError(f"model must be one of {MODELS}, got {model!r}")


def closed_loop_matrix(sigma: float, lam: float, k1: float, k2: float, model: str = "paper") -> np.ndarray:
    _check_model(model)
    if model == "commanded":
        return np.array([[1.0 - sigma**2 * lam * k1, sigma - sigma**2 * lam * k2],
                         [-sigma * lam * k1, 1.0 - sigma * lam * k2]])
    return np.array([[1.0, sigma], [-sigma * lam * k1, 1.0 - sigma * lam * k2]])


def mode_radius(sigma: float, lam, k1, k2, model: str = "paper") -> np.ndarray:
    """rho(M(lambda)) for arrays of lambda, k1, k2 (broadcast), from the quadratic's roots."""
    _check_model(model)
    lam = np.asarray(lam, dtype=float)
    k1 = np.asarray(k1, dtype=float)
    k2 = np.asarray(k2, dtype=float)
    if model == "commanded":
        b = 2.0 - sigma * lam * k2 - sigma**2 * lam * k1
        c = 1.0 - sigma * lam * k2
    else:
        b = 2.0 - sigma * lam * k2
        c = 1.0 - sigma * lam * k2 + sigma**2 * lam * k1
    disc = np.sqrt((b * b - 4.0 * c).astype(complex))
    return np.maximum(np.abs((b + disc) / 2.0), np.abs((b - disc) / 2.0))


def spectral_radius(eigenvalues, sigma: float, k1: float, k2: float, model: str = "paper") -> float:
    """Exact radius over the non-zero eigenvalues (0 when there are none)."""
    lam = np.asarray(eigenvalues, dtype=float)
    lam = lam[lam > ZERO_EIG_TOL]
    return float(mode_radius(sigma, lam, k1, k2, model).max()) if len(lam) else 0.0


def steps_to_shrink(radius: float, factor: float = 1000.0) -> float:
    """Steps for radius^t to fall by ``factor`` (inf when radius >= 1): the asymptotic rate,
    ignoring the transient constant s of o(t) = s v^t."""
    if radius >= 1.0:
        return math.inf
    if radius <= 0.0:
        return 1.0
    return float(math.ceil(math.log(factor) / -math.log(radius)))


def lemma_iii1_constants(m, epsilon: float) -> tuple[float, float]:
    """(s, v) of Lemma III.1 for a square matrix M: ||M^t|| <= s v^t with
    s = sqrt(n) (1 + 2/eps)^(n-1), v = rho(M) + eps ||M||."""
    m = np.asarray(m, dtype=float)
    n = m.shape[0]
    if epsilon <= 0:
        raise ParameterError("epsilon must be positive")
    s = math.sqrt(n) * (1.0 + 2.0 / epsilon) ** (n - 1)
    v = float(np.max(np.abs(np.linalg.eigvals(m))) + epsilon * np.linalg.norm(m, 2))
    return s, v


def convergence_rate(t, s: float, v: float) -> np.ndarray:
    """o(t) = s v^t."""
    return s * np.power(v, np.asarray(t, dtype=float))


def jointly_connected(ws) -> bool:
    """True when the union of the graphs ws is connected."""
    ws = [np.asarray(w) for w in ws]
    if not ws:
        raise ParameterError("need at least one graph")
    return is_connected(np.sum([w > 0 for w in ws], axis=0))


def schedule_joint_connectivity(w_of_slot, n_slots: int, interval_slots: int) -> np.ndarray:
    """For each whole interval of ``interval_slots`` slots in [0, n_slots), whether the union of
    W(t) = w_of_slot(t) over it is connected."""
    n_intervals = n_slots // interval_slots
    return np.array([
        jointly_connected([w_of_slot(k * interval_slots + j) for j in range(interval_slots)])
        for k in range(n_intervals)
    ], dtype=bool)


def _nonzero_eigenvalues(ws) -> np.ndarray:
    """The union of the non-zero Laplacian eigenvalues of one graph or a list of graphs
    (a disconnected graph contributes its components' non-zero eigenvalues)."""
    ws = [ws] if np.ndim(ws) == 2 else list(ws)
    lam = np.concatenate([laplacian_spectrum(w) for w in ws])
    return np.unique(lam[lam > ZERO_EIG_TOL])


def design_gains(ws, sigma: float, bounds=((1e-3, 1.0), (1e-3, 1.0)),
                 grid: int = 80, model: str = "paper") -> tuple[float, float, float]:
    """K = (k1, k2) within ``bounds`` minimising the worst spectral radius over the non-zero
    eigenvalues of the graph (or graphs) ``ws``; returns (k1, k2, radius).

    A dense grid search (the objective is a max of roots, not smooth) refined by Nelder-Mead
    from the best grid point, clipped to the bounds.
    """
    (k1_lo, k1_hi), (k2_lo, k2_hi) = bounds
    if not (0 < k1_lo < k1_hi and 0 < k2_lo < k2_hi) or sigma <= 0:
        raise ParameterError(f"bad gain bounds {bounds} or sigma {sigma}")
    lam = _nonzero_eigenvalues(ws)
    if len(lam) == 0:
        raise ParameterError("the graph has no links: no gains can form it")
    k1s = np.geomspace(k1_lo, k1_hi, grid)
    k2s = np.geomspace(k2_lo, k2_hi, grid)
    g1, g2 = np.meshgrid(k1s, k2s, indexing="ij")
    worst = mode_radius(sigma, lam[None, None, :], g1[..., None], g2[..., None], model).max(axis=2)
    best = np.unravel_index(np.argmin(worst), worst.shape)
    start = np.array([g1[best], g2[best]])
    lo, hi = np.array([k1_lo, k2_lo]), np.array([k1_hi, k2_hi])

    def objective(k):
        k = np.clip(k, lo, hi)
        return float(mode_radius(sigma, lam, k[0], k[1], model).max())

    res = minimize(objective, start, method="Nelder-Mead",
                   options={"xatol": 1e-7, "fatol": 1e-10, "maxiter": 2000})
    k = np.clip(res.x, lo, hi)
    if objective(k) > worst[best]:
        k = start
    return float(k[0]), float(k[1]), objective(k)


@dataclass(frozen=True)
class Analysis:
    """What ``groundstation check`` prints and the ground station uses to refuse gains."""

    n: int
    eigenvalues: tuple[float, ...]
    connected: bool
    n_components: int
    lambda_2: float
    lambda_max: float
    lemma_iii2_bound: float
    sigma: float
    k1: float
    k2: float
    paper_condition: bool  # Theorem III.1 with lambda_N
    paper_condition_switching: bool  # Theorem III.2 with lambda_m = the Lemma III.2 bound
    spectral_radius: float
    stable: bool
    steps_to_1000x: float | None  # None when it never shrinks
    model: str = "paper"

    def to_dict(self) -> dict:
        out = dict(self.__dict__)
        out["eigenvalues"] = list(self.eigenvalues)
        return out


def analyse(w, sigma: float, k1: float, k2: float, model: str = "paper") -> Analysis:
    """Spectrum, the paper's condition, the exact radius (of ``model``, see the module
    docstring) and the predicted convergence of W."""
    _check_model(model)
    w = validate_adjacency(w)
    for name, value in (("sigma", sigma), ("k1", k1), ("k2", k2)):
        if not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise ParameterError(f"{name} must be a finite number, got {value!r}")
    if sigma <= 0:
        raise ParameterError(f"sigma must be positive, got {sigma}")
    eig = laplacian_spectrum(w)
    connected = is_connected(w)
    radius = spectral_radius(eig, sigma, k1, k2, model)
    stable = bool(connected and len(eig) > 1 and radius < 1.0) or len(eig) == 1
    steps = steps_to_shrink(radius) if stable else math.inf
    return Analysis(
        n=len(eig),
        eigenvalues=tuple(float(e) for e in eig),
        connected=connected,
        n_components=int(connected_components(w).max() + 1),
        lambda_2=float(eig[1]) if len(eig) > 1 else 0.0,
        lambda_max=float(eig[-1]),
        lemma_iii2_bound=lemma_iii2_bound(w),
        sigma=float(sigma), k1=float(k1), k2=float(k2),
        paper_condition=bool(connected and paper_condition(sigma, k1, k2, float(eig[-1]))),
        paper_condition_switching=paper_condition(sigma, k1, k2, lemma_iii2_bound(w)),
        spectral_radius=radius,
        stable=stable,
        steps_to_1000x=None if math.isinf(steps) else steps,
        model=model,
    )
