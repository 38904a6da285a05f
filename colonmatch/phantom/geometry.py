"""Colon geometry: a tube swept along a smooth centreline, with folds and polyps.

The wall is a radial function r(s, θ) over arc length s along the centreline and angle θ
about it, in a rotation-minimising frame (N, B). One function serves the mesh (vertices on an
(s, θ) grid), the CT (signed radial distance per voxel) and the truth file, so the three agree
exactly. Overhangs cannot be expressed this way; pedunculated polyps are approximated by tall,
steep-sided bumps.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from colonmatch.phantom.settings import PhantomSettings


@dataclasses.dataclass(frozen=True)
class Centerline:
    """Samples every ``ds_mm`` along the centreline, with a rotation-minimising frame."""

    s_mm: np.ndarray        # (S,)
    points_mm: np.ndarray   # (S, 3)
    T: np.ndarray           # (S, 3) unit tangents
    N: np.ndarray           # (S, 3) unit normals of the frame
    B: np.ndarray           # (S, 3) T x N


@dataclasses.dataclass(frozen=True)
class Fold:
    s_mm: float
    theta_rad: float
    half_width_rad: float
    height_mm: float
    thickness_mm: float     # Gaussian sigma across the ridge
    bend_mm: float          # crescent: the ridge's s shifts by bend * (dθ / half_width)^2


@dataclasses.dataclass(frozen=True)
class Polyp:
    s_mm: float
    theta_rad: float
    diameter_mm: float
    height_mm: float
    kind: str               # "sessile" | "pedunculated"


@dataclasses.dataclass(frozen=True)
class Colon:
    centerline: Centerline
    radius_knots_mm: np.ndarray     # (K,) lumen radius at evenly spaced s knots
    modes: np.ndarray               # (M, 5): amplitude, freq (1/mm), angular order, phase, -
    folds: tuple[Fold, ...]
    polyps: tuple[Polyp, ...]
    taenia_phase_rad: float

    @property
    def length_mm(self) -> float:
        return float(self.centerline.s_mm[-1])

    # -- the wall ----------------------------------------------------------------------------
    def base_radius(self, s: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Radius without folds and polyps: R(s), the taeniae's triangular shape, irregularity."""
        knots_s = np.linspace(0.0, self.length_mm, len(self.radius_knots_mm))
        R = np.interp(s, knots_s, self.radius_knots_mm)
        r = R * (1.0 + 0.05 * np.cos(3.0 * (theta - self.taenia_phase_rad)))
        for amp, freq, order, phase, _ in self.modes:
            r = r + amp * np.cos(2 * np.pi * freq * s + order * theta + phase)
        return r

    def fold_height(self, s: np.ndarray, theta: np.ndarray) -> np.ndarray:
        out = np.zeros(np.broadcast(s, theta).shape)
        for f in self.folds:
            near = np.abs(s - f.s_mm) < f.bend_mm + 6 * f.thickness_mm
            if not np.any(near):
                continue
            ss, tt = np.broadcast_to(s, out.shape)[near], np.broadcast_to(theta, out.shape)[near]
            u = _wrap(tt - f.theta_rad) / f.half_width_rad
            taper = np.clip(1.0 - u * u, 0.0, None) ** 2
            s_ridge = f.s_mm + f.bend_mm * u * u
            out[near] += f.height_mm * taper * np.exp(-0.5 * ((ss - s_ridge) / f.thickness_mm) ** 2)
        return out

    def polyp_height(self, s: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Bump heights; the footprint is a disc of the polyp's diameter measured on the wall
        (3D distance from the base centre over the polyp-free wall), so that the wall's own
        curvature does not stretch it."""
        shape = np.broadcast(s, theta).shape
        s, theta = np.broadcast_to(s, shape), np.broadcast_to(theta, shape)
        out = np.zeros(shape)
        for p in self.polyps:
            a = p.diameter_mm / 2.0
            r0 = float(self.base_radius(np.array(p.s_mm), np.array(p.theta_rad)))
            cand = (np.abs(s - p.s_mm) < 1.6 * a) & (np.abs(r0 * _wrap(theta - p.theta_rad)) < 1.6 * a)
            if not np.any(cand):
                continue
            sc, tc = s[cand], theta[cand]
            wall = self._plain_wall_point(sc, tc)
            centre = self._plain_wall_point(np.array([p.s_mm]), np.array([p.theta_rad]))[0]
            u2 = ((wall - centre) ** 2).sum(-1) / (a * a)
            h = np.zeros(len(sc))
            inside = u2 < 1.0
            h[inside] = p.height_mm * _polyp_profile(u2[inside], p.kind)
            out[cand] += h
        return out

    def _plain_wall_point(self, s: np.ndarray, theta: np.ndarray) -> np.ndarray:
        C, _, N, B = self.frame_at(s)
        r = self.base_radius(s, theta) - self.fold_height(s, theta)
        return C + r[..., None] * (np.cos(theta)[..., None] * N + np.sin(theta)[..., None] * B)

    def wall_radius(self, s: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """r(s, θ) in mm: the distance of the wall from the centreline."""
        return self.base_radius(s, theta) - self.fold_height(s, theta) - self.polyp_height(s, theta)

    # -- frames and coordinates -------------------------------------------------------------
    def frame_at(self, s: np.ndarray):
        """Centreline point and frame (C, T, N, B) at arc lengths ``s`` (linear interpolation)."""
        cl = self.centerline
        s = np.clip(np.asarray(s, float), 0.0, self.length_mm)
        out = []
        for arr in (cl.points_mm, cl.T, cl.N, cl.B):
            out.append(np.stack([np.interp(s, cl.s_mm, arr[:, k]) for k in range(3)], -1))
        return out

    def wall_point(self, s, theta, *, with_polyps: bool = True) -> np.ndarray:
        s, theta = np.asarray(s, float), np.asarray(theta, float)
        if not with_polyps:
            return self._plain_wall_point(s, theta)
        C, _, N, B = self.frame_at(s)
        r = self.wall_radius(s, theta)
        return C + r[..., None] * (np.cos(theta)[..., None] * N + np.sin(theta)[..., None] * B)

    def radial_direction(self, s, theta) -> np.ndarray:
        """Unit vector from the centreline towards the wall at (s, θ)."""
        _, _, N, B = self.frame_at(s)
        theta = np.asarray(theta, float)
        return np.cos(theta)[..., None] * N + np.sin(theta)[..., None] * B

    def tube_coords(self, points_mm: np.ndarray, tree=None):
        """(s, θ, ρ) of (N, 3) points near the tube: arc length, angle, distance from the axis.

        Uses the nearest centreline sample, then projects on its tangent; valid while the
        point is closer to the axis than the centreline's radius of curvature.
        """
        from scipy.spatial import cKDTree

        cl = self.centerline
        tree = tree or cKDTree(cl.points_mm)
        _, idx = tree.query(points_mm, workers=-1)
        d = points_mm - cl.points_mm[idx]
        along = np.einsum("ij,ij->i", d, cl.T[idx])
        s = cl.s_mm[idx] + along
        perp = d - along[:, None] * cl.T[idx]
        x = np.einsum("ij,ij->i", perp, cl.N[idx])
        y = np.einsum("ij,ij->i", perp, cl.B[idx])
        return s, np.mod(np.arctan2(y, x), 2 * np.pi), np.hypot(x, y)

    def signed_distance(self, points_mm: np.ndarray, tree=None) -> np.ndarray:
        """Approximate signed distance to the lumen in mm: < 0 in the air, > 0 in the wall.

        Radial in the tube, capped by the end planes s = 0 and s = L (the segment is closed).
        """
        s, theta, rho = self.tube_coords(points_mm, tree)
        d_tube = rho - self.wall_radius(np.clip(s, 0.0, self.length_mm), theta)
        return np.maximum(d_tube, np.maximum(-s, s - self.length_mm))


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _polyp_profile(u2: np.ndarray, kind: str) -> np.ndarray:
    """Height profile over the squared normalised radius u² ∈ [0, 1): flat top, smooth base."""
    if kind == "pedunculated":
        return np.clip(1.0 - u2 * u2, 0.0, None) ** 0.7
    return (1.0 - u2) ** 2 * (1.0 + 2.0 * u2)


# -- construction ---------------------------------------------------------------------------

def _centerline(settings: PhantomSettings, rng: np.random.Generator) -> Centerline:
    L, ds = settings.length_mm, settings.ds_mm
    u = np.linspace(0.0, 1.6 * L, 20001)
    if settings.preset == "paper":
        # Transverse colon: runs right to left (LPS +x), sags inferiorly and anteriorly.
        w = np.pi * u / L
        raw = np.stack([u, -14.0 * np.sin(w) + 4 * np.sin(2 * w), -38.0 * np.sin(w) + 6.0 * np.sin(2 * w)], -1)
    else:
        comps = [u]
        for _ in range(2):
            c = np.zeros_like(u)
            for k in range(1, 4):
                amp = rng.uniform(-1, 1) * L / (6.0 * k ** 1.5)
                c += amp * np.sin(np.pi * k * u / L + rng.uniform(0, 2 * np.pi))
            comps.append(c)
        raw = np.stack(comps, -1)
        raw = raw @ _random_rotation(rng).T
    seg = np.linalg.norm(np.diff(raw, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.arange(0.0, L + 1e-9, ds)
    pts = np.stack([np.interp(s, arc, raw[:, k]) for k in range(3)], -1)
    if settings.preset == "random":
        # Keep the radius of curvature above 55 mm so tube coordinates stay unique.
        for _ in range(20):
            kappa = _curvature(pts, ds)
            if kappa.max() <= 1 / 55.0:
                break
            line = np.linspace(pts[0], pts[-1], len(pts))
            pts = line + 0.8 * (pts - line)
            seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            arc = np.concatenate([[0.0], np.cumsum(seg)])
            ext = L / arc[-1]
            pts = pts[0] + (pts - pts[0]) * ext
            seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            arc = np.concatenate([[0.0], np.cumsum(seg)])
            pts = np.stack([np.interp(s, arc, pts[:, k]) for k in range(3)], -1)
    T = np.gradient(pts, ds, axis=0)
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    N = np.zeros_like(T)
    n0 = np.cross(T[0], [0.0, 0.0, 1.0] if abs(T[0][2]) < 0.9 else [1.0, 0.0, 0.0])
    N[0] = n0 / np.linalg.norm(n0)
    for i in range(1, len(T)):
        n = N[i - 1] - np.dot(N[i - 1], T[i]) * T[i]
        N[i] = n / np.linalg.norm(n)
    B = np.cross(T, N)
    return Centerline(s_mm=s, points_mm=pts, T=T, N=N, B=B)


def _curvature(pts: np.ndarray, ds: float) -> np.ndarray:
    d1 = np.gradient(pts, ds, axis=0)
    d2 = np.gradient(d1, ds, axis=0)
    return np.linalg.norm(np.cross(d1, d2), axis=1) / np.linalg.norm(d1, axis=1) ** 3


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    from colonmatch.transforms import quat_to_R

    return quat_to_R(q)


def make_colon(settings: PhantomSettings) -> Colon:
    """Draw a colon from ``settings`` (deterministic in ``settings.seed``)."""
    rng = np.random.default_rng([settings.seed, 7])
    cl = _centerline(settings, rng)
    L = cl.s_mm[-1]
    r_lo, r_hi = settings.radius_mm
    n_knots = max(4, int(L / 40.0) + 1)
    knots = rng.uniform(r_lo + 1.5, r_hi - 1.5, n_knots)
    # Irregularity: low-amplitude modes periodic in θ so that no two places are alike.
    modes = np.stack([
        rng.uniform(0.15, 0.45, 14),
        rng.uniform(1 / 70.0, 1 / 12.0, 14),
        rng.integers(0, 7, 14).astype(float),
        rng.uniform(0, 2 * np.pi, 14),
        np.zeros(14),
    ], -1)
    # Haustral folds: stations along s, three crescents around the circumference at each.
    folds: list[Fold] = []
    stations: list[float] = []
    s = 12.0 + rng.uniform(0, 8)
    while s < L - 12.0:
        stations.append(s)
        phase = rng.uniform(0, 2 * np.pi)
        for j in range(3):
            folds.append(Fold(
                s_mm=float(s + rng.uniform(-2.5, 2.5)),
                theta_rad=float(phase + j * 2 * np.pi / 3 + rng.uniform(-0.25, 0.25)),
                half_width_rad=float(rng.uniform(np.radians(45), np.radians(62))),
                height_mm=float(rng.uniform(*settings.fold_height_mm)),
                thickness_mm=float(rng.uniform(1.3, 2.2)),
                bend_mm=float(rng.uniform(-3.0, 3.0)),
            ))
        s += rng.uniform(*settings.fold_spacing_mm)
    # Polyps: between folds, away from each other.
    gaps = [(a + b) / 2 for a, b in zip(stations[:-1], stations[1:], strict=True)]
    n = len(settings.polyp_diameters_mm)
    if settings.preset == "paper":
        # Like the paper's phantom: the 8 mm polyp in the first half, the 15 mm one in the second.
        picks = [min(gaps, key=lambda g: abs(g - 0.32 * L)), min(gaps, key=lambda g: abs(g - 0.62 * L))]
        thetas = [np.radians(200.0), np.radians(35.0)]
    else:
        order = rng.permutation(len(gaps))[:n]
        picks = [gaps[i] for i in sorted(order)]
        thetas = list(rng.uniform(0, 2 * np.pi, n))
    polyps = []
    for d, s_p, th in zip(settings.polyp_diameters_mm, picks, thetas, strict=False):
        kind = "pedunculated" if (settings.preset == "random" and d >= 10 and rng.random() < 0.3) else "sessile"
        ratio = 0.75 if kind == "pedunculated" else rng.uniform(0.36, 0.45)
        polyps.append(Polyp(s_mm=float(s_p), theta_rad=float(th), diameter_mm=float(d),
                            height_mm=float(d * ratio), kind=kind))
    if len(polyps) < n:
        raise ValueError(f"colon of {L:.0f} mm has room for {len(polyps)} polyps, asked for {n}")
    return Colon(centerline=cl, radius_knots_mm=knots, modes=modes, folds=tuple(folds),
                 polyps=tuple(polyps), taenia_phase_rad=float(rng.uniform(0, 2 * np.pi)))


@dataclasses.dataclass(frozen=True)
class WallMesh:
    """The wall as a closed triangle mesh, with (s, θ) per triangle corner for texturing."""

    vertices_mm: np.ndarray     # (V, 3)
    triangles: np.ndarray       # (F, 3) int32, counter-clockwise seen from inside the lumen
    corner_st: np.ndarray       # (F, 3, 2) (s mm, θ rad, unwrapped across the seam)
    vertex_normals: np.ndarray  # (V, 3) unit, into the lumen


def make_mesh(colon: Colon, *, n_theta: int | None = None) -> WallMesh:
    """Tessellate the wall on an (s, θ) grid, closed by flat caps at both ends."""
    cl = colon.centerline
    S = len(cl.s_mm)
    if n_theta is None:
        n_theta = int(np.ceil(2 * np.pi * colon.radius_knots_mm.max() * 1.1 / 0.5 / 8) * 8)
    theta = np.arange(n_theta) * (2 * np.pi / n_theta)
    ss, tt = np.meshgrid(cl.s_mm, theta, indexing="ij")
    r = colon.wall_radius(ss, tt)
    ring = np.cos(tt)[..., None] * cl.N[:, None] + np.sin(tt)[..., None] * cl.B[:, None]
    V = (cl.points_mm[:, None] + r[..., None] * ring).reshape(-1, 3)
    idx = np.arange(S * n_theta).reshape(S, n_theta)
    i0, j0 = np.meshgrid(np.arange(S - 1), np.arange(n_theta), indexing="ij")
    j1 = (j0 + 1) % n_theta
    a, b, c, d = idx[i0, j0], idx[i0 + 1, j0], idx[i0 + 1, j1], idx[i0, j1]
    tri = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    th_j1 = np.where(j1 == 0, 2 * np.pi, theta[j1 % n_theta])
    sa, sb = cl.s_mm[i0], cl.s_mm[i0 + 1]
    ta, tb = theta[j0], th_j1
    st = np.concatenate([
        np.stack([np.stack([sa, ta], -1), np.stack([sb, ta], -1), np.stack([sb, tb], -1)], -2).reshape(-1, 3, 2),
        np.stack([np.stack([sa, ta], -1), np.stack([sb, tb], -1), np.stack([sa, tb], -1)], -2).reshape(-1, 3, 2),
    ])
    # Caps: a fan from the centreline end points.
    c0, c1 = len(V), len(V) + 1
    V = np.concatenate([V, cl.points_mm[[0, -1]]])
    jj = np.arange(n_theta)
    cap0 = np.stack([np.full(n_theta, c0), idx[0, (jj + 1) % n_theta], idx[0, jj]], -1)
    cap1 = np.stack([np.full(n_theta, c1), idx[-1, jj], idx[-1, (jj + 1) % n_theta]], -1)
    tri = np.concatenate([tri, cap0, cap1]).astype(np.int32)
    th_next = np.where(jj + 1 == n_theta, 2 * np.pi, theta[(jj + 1) % n_theta])
    cap_st0 = np.stack([np.stack([np.zeros(n_theta), theta], -1), np.stack([np.zeros(n_theta), th_next], -1),
                        np.stack([np.zeros(n_theta), theta], -1)], -2)
    cap_st0[:, 0, 1] = theta
    L = cl.s_mm[-1]
    cap_st1 = cap_st0.copy()
    cap_st1[..., 0] = L
    cap_st1[:, 1, 1], cap_st1[:, 2, 1] = theta, th_next
    st = np.concatenate([st, cap_st0, cap_st1])
    # Orient every face into the lumen: its normal must point towards the centreline.
    fn = np.cross(V[tri[:, 1]] - V[tri[:, 0]], V[tri[:, 2]] - V[tri[:, 0]])
    n_tube = 2 * (S - 1) * n_theta
    centre = cl.points_mm[np.clip(np.searchsorted(cl.s_mm, st[:n_tube, 0, 0]), 0, S - 1)]
    inward = np.einsum("ij,ij->i", fn[:n_tube], centre - V[tri[:n_tube, 0]])
    if np.median(inward) < 0:
        tri[:, [1, 2]] = tri[:, [2, 1]]
        st[:, [1, 2]] = st[:, [2, 1]]
    # Caps: inward means along +T at s = 0 and along -T at s = L.
    fn = np.cross(V[tri[:, 1]] - V[tri[:, 0]], V[tri[:, 2]] - V[tri[:, 0]])
    for sl, sign, T in ((slice(n_tube, n_tube + n_theta), 1, cl.T[0]), (slice(n_tube + n_theta, None), -1, cl.T[-1])):
        if np.median(fn[sl] @ T) * sign < 0:
            sub = tri[sl].copy()
            tri[sl] = sub[:, [0, 2, 1]]
            sst = st[sl].copy()
            st[sl] = sst[:, [0, 2, 1]]
    fn = np.cross(V[tri[:, 1]] - V[tri[:, 0]], V[tri[:, 2]] - V[tri[:, 0]])
    vn = np.zeros_like(V)
    for k in range(3):
        np.add.at(vn, tri[:, k], fn)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
    return WallMesh(vertices_mm=V, triangles=tri, corner_st=st.astype(np.float32), vertex_normals=vn)
