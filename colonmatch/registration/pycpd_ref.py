"""pycpd 2.0.0 as a reference method: the same normalised inputs and starts as :mod:`cpd`.

pycpd uses row vectors (``TY = s * Y @ R + t``: its R is the transpose of the paper's),
an absolute tolerance on its objective, rejects initial rotations of 91 deg or more and
ignores ``scale=``. So each start is applied to Y beforehand and pycpd runs from the
identity; the composition is the same similarity, since the M-step (Fig. 2) is closed form.
"""

from __future__ import annotations

import numpy as np

from colonmatch.registration.cpd import Normalization, denormalize, initial_sigma2


def pycpd_rigid(target: np.ndarray, source: np.ndarray, *, T_init: np.ndarray | None = None,
                w: float = 0.1, tolerance: float = 1e-3, max_iterations: int = 100,
                sigma2: float | None = None, callback=None):
    """pycpd's RigidRegistration of ``source`` onto ``target`` from one or B starts.

    Args:
        target: (N, 3).  source: (M, 3).  T_init: (4, 4) or (B, 4, 4) target <- source.
        tolerance: pycpd's absolute tolerance on its objective q.
        sigma2: initial variance in normalised units (default: Fig. 2's, from the start).
    Returns:
        T_target_source (B, 4, 4), sigma in target units (B,), iterations (B,).
    """
    from pycpd import RigidRegistration

    X, Y = np.asarray(target, float), np.asarray(source, float)
    nx, ny = Normalization.of(X), Normalization.of(Y)
    Xn, Yn = nx.apply(X), ny.apply(Y)
    Tn0 = np.eye(4)[None] if T_init is None else (
        nx.matrix @ np.asarray(T_init, float).reshape(-1, 4, 4) @ np.linalg.inv(ny.matrix))
    Ts, sig, its = [], [], []
    for T0 in Tn0:
        Y0 = Yn @ T0[:3, :3].T + T0[:3, 3]
        s2 = float(initial_sigma2(Xn, Y0[None])[0]) if sigma2 is None else sigma2
        reg = RigidRegistration(X=Xn, Y=Y0, sigma2=s2, w=w, tolerance=tolerance,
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
