"""Rigid Coherent Point Drift with scale (Myronenko & Song 2010, Fig. 2), batched over starts.

The paper (Roth et al. 2014, eq. 3) registers the OC cloud Y (source, M points, the GMM
centroids) to a CTC patch X (target, N points, the data) and takes sigma = sqrt(sigma2) at
convergence as the matching cost.

Faithful to the reference implementation (cpd_rigid.m): both clouds normalised to zero mean
and unit RMS radius, outlier weight w = 0.1, stop on the relative change of the negative
log-likelihood L below tol = 1e-5 or after 150 iterations, SVD with a reflection guard.
Fast: the E-step is one float32 2-D matrix product of augmented coordinates,
``[TY/sigma2, -|TY|^2/(2 sigma2)] @ [X; 1]``, which differs from ``-|x_n - TY_m|^2 / 2 sigma2``
by a per-column constant; the per-column max is subtracted (log-sum-exp) and the exponent
clipped at ``exp_floor`` so that exp never produces float32 subnormals (10-30x slower).
No M x N x D temporaries. B starts run side by side: all of them share Y, X and one matrix
product; a start that has converged drops out.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from colonmatch.transforms import similarity_parts

D = 3


@dataclasses.dataclass(frozen=True)
class CPDSettings:
    """Rigid CPD settings; defaults are the reference implementation's."""

    w: float = 0.1                 # weight of the uniform outlier component, 0 <= w < 1
    tol: float = 1e-5              # relative change of L that ends the iterations
    max_iterations: int = 150
    scale: bool = True             # estimate the scale; False keeps each start's scale
    exp_floor: float = -80.0       # clip of the shifted exponent (float32 stays normal)


@dataclasses.dataclass(frozen=True)
class CPDState:
    """B rigid-CPD iterates in normalised coordinates: TY = s * Y @ R.T + t.

    Attributes:
        s: (B,) scale.  R: (B, 3, 3) rotation (column-vector convention).  t: (B, 3).
        sigma2: (B,) GMM variance.  L: (B,) negative log-likelihood of the last E-step.
        n_iterations: (B,) iterations run.  converged: (B,) relative change of L <= tol.
        done: (B,) no more iterations (converged, sigma2 collapsed).
    """

    s: np.ndarray
    R: np.ndarray
    t: np.ndarray
    sigma2: np.ndarray
    L: np.ndarray
    n_iterations: np.ndarray
    converged: np.ndarray
    done: np.ndarray

    @property
    def T(self) -> np.ndarray:
        """(B, 4, 4) similarity, normalised target <- normalised source."""
        T = np.zeros((len(self.s), 4, 4))
        T[:, :3, :3] = self.s[:, None, None] * self.R
        T[:, :3, 3] = self.t
        T[:, 3, 3] = 1.0
        return T

    def take(self, idx: np.ndarray) -> CPDState:
        """The starts ``idx`` only."""
        return CPDState(*(getattr(self, f.name)[idx] for f in dataclasses.fields(self)))


@dataclasses.dataclass(frozen=True)
class Normalization:
    """p_normalised = (p - mean) / scale (the reference's cpd_normalize), per cloud."""

    mean: np.ndarray
    scale: float

    @staticmethod
    def of(P: np.ndarray) -> Normalization:
        mean = P.mean(0)
        return Normalization(mean, float(np.sqrt(((P - mean) ** 2).sum(1).mean())))

    def apply(self, P: np.ndarray) -> np.ndarray:
        return (P - self.mean) / self.scale

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) raw -> normalised."""
        N = np.eye(4) / self.scale
        N[3, 3] = 1.0
        N[:3, 3] = -self.mean / self.scale
        return N


def initial_sigma2(X: np.ndarray, TY: np.ndarray) -> np.ndarray:
    """sigma2 = sum_mn |x_n - TY_m|^2 / (D M N) (Fig. 2, initialisation), in closed form.

    Args:
        X: (N, 3).  TY: (B, M, 3).
    Returns:
        (B,).
    """
    N, M = len(X), TY.shape[1]
    xx = (X**2).sum() / N
    yy = (TY**2).sum((1, 2)) / M
    cross = 2.0 * TY.mean(1) @ X.mean(0)
    return (xx + yy - cross) / D


def state_from_T(T: np.ndarray, X: np.ndarray, Y: np.ndarray,
                 sigma2: np.ndarray | None = None) -> CPDState:
    """Starting state from (B, 4, 4) similarities in normalised coordinates."""
    T = np.asarray(T, float).reshape(-1, 4, 4)
    B = len(T)
    s, R, t = similarity_parts(T)
    if sigma2 is None:
        sigma2 = initial_sigma2(X, s[:, None, None] * Y[None] @ R.transpose(0, 2, 1) + t[:, None])
    return CPDState(s, R, t, np.asarray(sigma2, float).reshape(B).copy(), np.full(B, np.nan),
                    np.zeros(B, int), np.zeros(B, bool), np.zeros(B, bool))


def _e_step(Xa: np.ndarray, xx: np.ndarray, TY: np.ndarray, sigma2: np.ndarray, w: float,
            exp_floor: float, X32: np.ndarray, work: np.ndarray):
    """E-step (Fig. 2): P1, Pt1, PX and the negative log-likelihood L for B starts.

    Args:
        Xa: (4, N) float32, [X^T; 1].  xx: (N,) |x_n|^2 (float64).  TY: (B, M, 3).
        sigma2: (B,).  X32: (N, 3) float32.  work: float32 buffer of >= B*M*N elements,
            reused across iterations (fresh large arrays cost page faults every time).
    Returns:
        P1 (B, M), Pt1 (B, N), PX (B, M, 3), L (B,).
    """
    B, M, _ = TY.shape
    N = Xa.shape[1]
    Ya = np.empty((B * M, 4), np.float32)
    Ya[:, :3] = (TY / sigma2[:, None, None]).reshape(-1, 3)
    Ya[:, 3] = (-(TY**2).sum(2) / (2.0 * sigma2[:, None])).ravel()
    # One GEMM: E[b, m, n] = -|x_n - TY_bm|^2 / (2 sigma2_b) + |x_n|^2 / (2 sigma2_b).
    E2 = work[:B * M * N].reshape(B * M, N)
    np.matmul(Ya, Xa, out=E2)
    E = E2.reshape(B, M, N)
    colmax = E.max(1)                                           # (B, N)
    np.subtract(E, colmax[:, None, :], out=E)
    np.maximum(E, exp_floor, out=E)
    np.exp(E, out=E)                                            # K: exp(shifted exponent)
    S = (np.ones((B, 1, M), np.float32) @ E)[:, 0].astype(np.float64)    # (B, N)
    shift = colmax - xx[None] / (2.0 * sigma2[:, None])         # true exponent of the max
    # Uniform outlier term c = (2 pi sigma2)^(D/2) w/(1-w) M/N  (eq. 7 with Fig. 2's c).
    with np.errstate(divide="ignore"):
        log_c = 0.5 * D * np.log(2 * np.pi * sigma2) + np.log(w / (1 - w)) + np.log(M / N)
    den = S + np.exp(np.minimum(log_c[:, None] - shift, 80.0))  # c shifted like K
    inv = 1.0 / den
    Pt1 = S * inv
    Wt = np.empty((B, N, 4), np.float32)
    Wt[..., :3] = X32[None] * inv[..., None]
    Wt[..., 3] = inv
    G = E @ Wt                                                  # (B, M, 4): [P X, P 1]
    # L = -sum_n log(sum_m exp(-|x_n - TY_m|^2 / 2 sigma2) + c) + D N log(sigma2) / 2.
    L = -np.logaddexp(shift + np.log(S), log_c[:, None]).sum(1) + 0.5 * D * N * np.log(sigma2)
    return G[..., 3].astype(np.float64), Pt1, G[..., :3].astype(np.float64), L


def _m_step(X: np.ndarray, xx: np.ndarray, Y: np.ndarray, yy: np.ndarray, P1, Pt1, PX,
            s_fixed: np.ndarray | None):
    """M-step (Fig. 2): R, s, t, sigma2 for B starts; ``s_fixed`` (B,) skips the scale."""
    Np = Pt1.sum(1)                                             # (B,)
    mu_x = Pt1 @ X / Np[:, None]                                # (B, 3)
    mu_y = P1 @ Y / Np[:, None]
    # A = X_hat^T P^T Y_hat = (P X)^T Y - Np mu_x mu_y^T.
    A = PX.transpose(0, 2, 1) @ Y - Np[:, None, None] * mu_x[:, :, None] * mu_y[:, None, :]
    U, Sv, Vt = np.linalg.svd(A)
    C = np.ones((len(Np), 3))
    C[:, 2] = np.linalg.det(U @ Vt)                             # reflection guard
    R = (U * C[:, None, :]) @ Vt                                # R = U C V^T (eq. 9)
    trAR = (Sv * C).sum(1)                                      # tr(A^T R)
    xPx = Pt1 @ xx - Np * (mu_x**2).sum(1)                      # tr(X_hat^T d(Pt1) X_hat)
    yPy = P1 @ yy - Np * (mu_y**2).sum(1)                       # tr(Y_hat^T d(P1) Y_hat)
    if s_fixed is None:
        s = trAR / yPy
        sigma2 = np.abs(xPx - s * trAR) / (Np * D)
    else:
        s = s_fixed
        sigma2 = np.abs(xPx - 2 * s * trAR + s * s * yPy) / (Np * D)
    t = mu_x - s[:, None] * (R @ mu_y[:, :, None])[..., 0]
    return s, R, t, sigma2


def cpd_iterate(X: np.ndarray, Y: np.ndarray, state: CPDState, settings: CPDSettings, *,
                max_iterations: int | None = None,
                callback: Callable[[int, CPDState], None] | None = None) -> CPDState:
    """Run rigid-CPD EM iterations on B starts in normalised coordinates.

    Args:
        X: (N, 3) target (normalised).  Y: (M, 3) source (normalised).
        state: B starting iterates (see :func:`state_from_T`).
        max_iterations: iterations to run now (default: up to ``settings.max_iterations``
            in total); a start stops earlier when converged.
        callback: called after every iteration with (iteration, state of all B starts).
    Returns:
        The B iterates; ``L`` restarts here, so a resumed run (other X, Y) is not compared
        with the previous one's likelihood.
    """
    X = np.asarray(X, float)
    Y = np.asarray(Y, float)
    Xa = np.vstack([X.T, np.ones((1, len(X)))]).astype(np.float32)
    X32 = X.astype(np.float32)
    xx, yy = (X**2).sum(1), (Y**2).sum(1)
    s, R, t = state.s.copy(), state.R.copy(), state.t.copy()
    sigma2, n_it = state.sigma2.copy(), state.n_iterations.copy()
    L, conv, done = np.full(len(s), np.nan), state.converged.copy(), state.done.copy()
    work = np.empty(len(s) * len(Y) * len(X), np.float32)
    budget = settings.max_iterations if max_iterations is None else max_iterations
    for it in range(budget):
        act = np.flatnonzero(~done & (n_it < settings.max_iterations) & (sigma2 > 1e-8))
        if not len(act):
            break
        TY = s[act, None, None] * (Y[None] @ R[act].transpose(0, 2, 1)) + t[act, None]
        P1, Pt1, PX, L_new = _e_step(Xa, xx, TY, sigma2[act], settings.w, settings.exp_floor,
                                     X32, work)
        ntol = np.abs((L_new - L[act]) / L_new)                 # NaN on the first iteration
        L[act] = L_new
        fixed = None if settings.scale else s[act]
        s[act], R[act], t[act], sigma2[act] = _m_step(X, xx, Y, yy, P1, Pt1, PX, fixed)
        n_it[act] += 1
        newly = ntol <= settings.tol
        conv[act] |= newly
        done[act] |= newly
        if callback is not None:
            callback(it, CPDState(s, R, t, sigma2, L, n_it, conv, done))
    done |= (n_it >= settings.max_iterations) | (sigma2 <= 1e-8)
    return CPDState(s, R, t, sigma2, L, n_it, conv, done)


def cpd_rigid(target: np.ndarray, source: np.ndarray, *,
              T_init: np.ndarray | None = None,
              settings: CPDSettings = CPDSettings(),
              callback: Callable[[int, CPDState], None] | None = None
              ) -> tuple[np.ndarray, np.ndarray, CPDState]:
    """Rigid CPD of ``source`` onto ``target`` in raw units, from one or B starts.

    Args:
        target: (N, 3) X, e.g. a CTC patch in mm.  source: (M, 3) Y, e.g. the OC cloud.
        T_init: (4, 4) or (B, 4, 4) target <- source similarities to start from
            (default: the identity in normalised coordinates, as the reference).
    Returns:
        T_target_source (B, 4, 4), sigma in target units (B,), and the normalised state.
    """
    X, Y = np.asarray(target, float), np.asarray(source, float)
    nx, ny = Normalization.of(X), Normalization.of(Y)
    Xn, Yn = nx.apply(X), ny.apply(Y)
    if T_init is None:
        Tn = np.eye(4)[None]
    else:
        Tn = nx.matrix @ np.asarray(T_init, float).reshape(-1, 4, 4) @ np.linalg.inv(ny.matrix)
    state = cpd_iterate(Xn, Yn, state_from_T(Tn, Xn, Yn), settings, callback=callback)
    return denormalize(state.T, nx, ny), np.sqrt(state.sigma2) * nx.scale, state


def denormalize(Tn: np.ndarray, nx: Normalization, ny: Normalization) -> np.ndarray:
    """(B, 4, 4) normalised similarities -> raw target <- raw source."""
    return np.linalg.inv(nx.matrix) @ Tn @ ny.matrix
