"""pycpd 2.0.0 as a reference method: the same normalised inputs and starts as :mod:`cpd`.

pycpd uses row vectors (``TY = s * Y @ R + t``: its R is the transpose of the paper's),
an absolute tolerance on its objective, rejects initial rotations of 91 deg or more and
silently ignores ``scale=`` (it always estimates the scale). So each start is applied to Y
beforehand and pycpd runs from the identity; the composition is the same similarity, since
the M-step (Fig. 2) is closed form. ``scale=False`` runs :class:`FixedScaleRigid` instead.
"""

from __future__ import annotations

import numpy as np
from pycpd import RigidRegistration

from colonmatch.registration.cpd import Normalization, denormalize, initial_sigma2


class FixedScaleRigid(RigidRegistration):
    """pycpd's rigid CPD with the scale held at its start (s = 1): the M-step solves for R
    (eq. 9) and t only, and sigma2 takes Fig. 2's form for a fixed s,
    (xPx - 2 s tr(A^T R) + s^2 yPy) / (Np D), which pycpd shortens using the optimal s."""

    def update_transform(self):
        s = self.s
        super().update_transform()                      # R, and a free s and t
        mu_x = self.Pt1 @ self.X / self.Np
        mu_y = self.P1 @ self.Y / self.Np
        self.s = s
        self.t = mu_x - s * self.R.T @ mu_y

    def update_variance(self):
        super().update_variance()                       # the objective q for this s
        trAR = np.trace(self.A @ self.R)
        xPx = self.Pt1 @ np.sum(self.X_hat**2, axis=1)
        s = self.s
        self.sigma2 = (xPx - 2 * s * trAR + s * s * self.YPY) / (self.Np * self.D)
        if self.sigma2 <= 0:
            self.sigma2 = self.tolerance / 10


def pycpd_rigid(target: np.ndarray, source: np.ndarray, *, T_init: np.ndarray | None = None,
                w: float = 0.1, tolerance: float = 1e-3, max_iterations: int = 100,
                sigma2: float | None = None, scale: bool = True, callback=None):
    """pycpd's RigidRegistration of ``source`` onto ``target`` from one or B starts.

    Args:
        target: (N, 3).  source: (M, 3).  T_init: (4, 4) or (B, 4, 4) target <- source.
        tolerance: pycpd's absolute tolerance on its objective q.
        sigma2: initial variance in normalised units (default: Fig. 2's, from the start).
        scale: estimate the scale (pycpd's own); False keeps each start's scale.
    Returns:
        T_target_source (B, 4, 4), sigma in target units (B,), iterations (B,).
    """
    X, Y = np.asarray(target, float), np.asarray(source, float)
    nx, ny = Normalization.of(X), Normalization.of(Y)
    Xn, Yn = nx.apply(X), ny.apply(Y)
    Tn0 = np.eye(4)[None] if T_init is None else (
        nx.matrix @ np.asarray(T_init, float).reshape(-1, 4, 4) @ np.linalg.inv(ny.matrix))
    registration = RigidRegistration if scale else FixedScaleRigid
    Ts, sig, its = [], [], []
    for T0 in Tn0:
        Y0 = Yn @ T0[:3, :3].T + T0[:3, 3]
        s2 = float(initial_sigma2(Xn, Y0[None])[0]) if sigma2 is None else sigma2
        reg = registration(X=Xn, Y=Y0, sigma2=s2, w=w, tolerance=tolerance,
                           max_iterations=max_iterations)
        reg.register(callback=callback or (lambda **kw: None))
        s, R_row, t = reg.get_registration_parameters()
        T = np.eye(4)
        T[:3, :3] = s * R_row.T
        T[:3, 3] = np.ravel(t)
        Ts.append(T @ T0)
        sig.append(np.sqrt(reg.sigma2))
        its.append(reg.iteration)
    Tn = np.array(Ts)
    return denormalize(Tn, nx, ny), np.array(sig) * nx.scale, np.array(its)
