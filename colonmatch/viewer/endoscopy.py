"""Virtual endoscopy: the CTC colon seen from the registered OC camera, beside the real frame.

Issue 16, items 1 and 2. For a frame ``j`` of the sweep and a patch's transform ``T_ct_oc``
(a similarity, from ``score/transforms.npz``), the OC camera ``T_oc_cam[j]`` (recon/poses.txt)
placed in CT is :func:`registered_camera`; :class:`VirtualEndoscope` ray casts the CTC colon
mesh from it (Open3D ``RaycastingScene``, server side) with the scope's own light, so that the
rendering looks like the frame the reconstruction saw (:class:`FrameReader`). Where the
registration is right the two line up; :func:`lineup` measures it on the images,
:func:`depth_agreement` on the depth when the frame's true depth is known (a phantom).
:func:`viewer_camera` gives viser's camera (pose and vertical field of view) for "fly to the
registered scope". No viser import here: the GUI wires these.

Everything is in CT physical mm (LPS) unless a name says otherwise; cameras follow OpenCV
(x right, y down, z forward), as the reconstruction's poses do.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import OrderedDict
from pathlib import Path
from typing import Literal, NamedTuple

import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics

__all__ = [
    "DepthAgreement", "FrameReader", "Headlight", "LineUp", "Rendering", "Sweep",
    "ViewerCamera", "VirtualEndoscope", "blend", "depth_agreement", "flicker", "frame_image",
    "lineup", "load_sweep", "registered_camera", "side_by_side", "viewer_camera",
]

Shading = Literal["headlight", "flat"]
SHADINGS = ("headlight", "flat")


# ----- cameras -----

def registered_camera(T_ct_oc: np.ndarray, T_oc_cam: np.ndarray) -> np.ndarray:
    """The OC camera placed in CT by a registration: (4, 4) rigid ``T_ct_cam``.

    ``T_ct_oc = [s·R | t]`` maps OC points to CT mm. The camera centre is a point, so it moves
    as points do (``s·R·c + t``); its axes are directions, so they turn by ``R`` alone. The
    scale is left out of the camera: the virtual camera looks at CT millimetres, and a
    similarity scales distances but not angles, so the frame's rays (its intrinsics) and the
    camera's orientation are the same in both worlds, only the depths are ``s`` times longer.

    Args:
        T_ct_oc: (4, 4) similarity, OC → CT.
        T_oc_cam: (4, 4) camera → OC world (TUM ``T_world_cam``); its rotation may carry a
            scale too (it is removed the same way).
    """
    from colonmatch.viewer.geometry import rotation_and_scale

    T_ct_oc = np.asarray(T_ct_oc, float)
    T_oc_cam = np.asarray(T_oc_cam, float)
    R, _ = rotation_and_scale(T_ct_oc[:3, :3])
    R_cam, _ = rotation_and_scale(T_oc_cam[:3, :3])
    T = np.eye(4)
    T[:3, :3] = R @ R_cam
    T[:3, 3] = T_ct_oc[:3, :3] @ T_oc_cam[:3, 3] + T_ct_oc[:3, 3]
    return T


class ViewerCamera(NamedTuple):
    """A viser client camera (``client.camera``), in the scene's CT mm.

    viser 1.1.1 (``viser/_viser.py``, ``CameraHandle``) follows OpenCV: ``wxyz`` is the
    rotation R of ``P_world = R·p_camera + position``, with the camera looking along its +z,
    its up being −y and its right +x; ``fov`` is the *vertical* field of view in radians.
    Setting ``wxyz`` moves ``look_at`` along +z and keeps the old up direction where it can,
    so set ``position``, then ``up_direction``, then ``look_at`` (``look_at`` after
    ``position``: a position update drags ``look_at`` along), then ``fov``.
    """

    position: np.ndarray       # (3,) camera centre
    wxyz: np.ndarray           # (4,) scalar-first quaternion of R_ct_cam
    fov_y: float               # radians, vertical
    look_at: np.ndarray        # (3,) a point ahead on the optical axis
    up_direction: np.ndarray   # (3,) −y of the camera


def viewer_camera(T_ct_cam: np.ndarray, intrinsics: Intrinsics, *,
                  look_distance_mm: float = 20.0) -> ViewerCamera:
    """viser's camera for "fly to the registered scope": pose, look-at and vertical fov.

    viser's camera is an ideal pinhole with a centred principal point: the fov is the one
    that shows the frame's full height, ``2·atan(H / 2 / fy)`` (the processed frame's;
    the field and resize change ``H`` and ``fy`` alike). The browser's own aspect ratio
    decides the horizontal extent.
    """
    from colonmatch.transforms import R_to_quat

    T = np.asarray(T_ct_cam, float)
    q = R_to_quat(T[:3, :3])                       # (x, y, z, w)
    position = T[:3, 3].copy()
    fov = float(2.0 * np.arctan2(intrinsics.height / 2.0, intrinsics.fy))
    return ViewerCamera(position=position, wxyz=np.array([q[3], q[0], q[1], q[2]]), fov_y=fov,
                        look_at=position + look_distance_mm * T[:3, 2], up_direction=-T[:3, 1])


def ray_directions(intrinsics: Intrinsics) -> np.ndarray:
    """(H, W, 3) float32 camera-frame ray through each pixel centre, scaled to z = 1 (so a
    ray's hit parameter is the pixel's z-depth). Distortion (``opencv``/``fisheye``) is
    undone, as OpenCV's ``undistortPoints`` does."""
    import cv2

    k = intrinsics
    u, v = np.meshgrid(np.arange(k.width, dtype=np.float64), np.arange(k.height, dtype=np.float64))
    if k.model == "pinhole" or not any(k.dist):
        xy = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy], -1).reshape(-1, 2)
    else:
        pix = np.stack([u.ravel(), v.ravel()], -1).reshape(-1, 1, 2)
        dist = np.asarray(k.dist, float)
        undistort = cv2.fisheye.undistortPoints if k.model == "fisheye" else cv2.undistortPoints
        xy = undistort(pix, k.K, dist).reshape(-1, 2)
    d = np.concatenate([xy, np.ones((len(xy), 1))], -1)
    return d.reshape(k.height, k.width, 3).astype(np.float32)


# ----- rendering -----

@dataclasses.dataclass(frozen=True)
class Headlight:
    """The scope's light and camera response, as the phantom's video was rendered.

    The defaults are ``colonmatch/phantom/render.py``'s ``LightSettings`` and ``expose``
    (kept in step by hand: the viewer does not import the phantom): the light at the tip,
    irradiance ∝ cos(incidence) / d² · cos(off-axis)^``falloff_power``, vignetting
    1 − ``vignetting``·r² (r = 1 at the frame's left and right edges), an automatic gain that
    puts the median at ``target_median`` (linear), a soft knee and gamma. The specular
    highlights and the noise are left out: they are not geometry.

    Attributes:
        albedo_rgb: linear albedo of plain shading (the phantom's pink mucosa base).
    """

    falloff_power: float = 1.5
    vignetting: float = 0.3
    target_median: float = 0.2
    knee: float = 1.6
    gamma: float = 2.2
    albedo_rgb: tuple[float, float, float] = (0.86, 0.50, 0.46)


@dataclasses.dataclass(frozen=True)
class Rendering:
    """One virtual-endoscopy image.

    Attributes:
        image_rgb: (H, W, 3) uint8, black where no wall is hit.
        depth_mm: (H, W) float32 z-depth along the camera's axis, NaN where no wall is hit.
        normals: (H, W, 3) float32 unit wall normals (CT frame, as the mesh's), NaN off the wall.
        hit: (H, W) bool, where a ray hit the wall.
        shading: (H, W) float32 linear irradiance × cos(incidence) before gain (0 off the wall):
            the geometry's share of the brightness, without colours.
    """

    image_rgb: np.ndarray
    depth_mm: np.ndarray
    normals: np.ndarray
    hit: np.ndarray
    shading: np.ndarray


class VirtualEndoscope:
    """Ray casts a triangle mesh (the CTC colon) from registered cameras.

    The Open3D ``RaycastingScene`` is built once (its BVH is the expensive part); rays per
    intrinsics are cached. ``render`` may be called from several threads: Open3D's cast
    releases the GIL and holds no per-call state.

    Args:
        vertices: (V, 3) mesh vertices, CT mm.
        faces: (F, 3) triangles.
        vertex_normals: (V, 3) unit normals (interpolated over each triangle for smooth
            shading); None = the triangles' own normals (faceted).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray,
                 vertex_normals: np.ndarray | None = None):
        import open3d as o3d

        self.vertices = np.ascontiguousarray(vertices, np.float32)
        self.faces = np.ascontiguousarray(faces, np.int64)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3 or len(self.vertices) == 0:
            raise InputError("vertices", f"must be (V, 3) with V > 0, got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise InputError("faces", f"must be (F, 3) with F > 0, got {self.faces.shape}")
        if self.faces.min() < 0 or self.faces.max() >= len(self.vertices):
            raise InputError("faces", f"index outside the {len(self.vertices)} vertices")
        self.vertex_normals = (None if vertex_normals is None
                               else np.ascontiguousarray(vertex_normals, np.float32))
        if self.vertex_normals is not None and self.vertex_normals.shape != self.vertices.shape:
            raise InputError("vertex_normals", f"must be {self.vertices.shape}, got "
                             f"{self.vertex_normals.shape}")
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(self.vertices),
                                 o3d.core.Tensor(self.faces.astype(np.uint32)))
        self._rays: dict[Intrinsics, np.ndarray] = {}
        self._lock = threading.Lock()

    def rays(self, intrinsics: Intrinsics) -> np.ndarray:
        """(H·W, 3) z = 1 camera-frame rays of ``intrinsics`` (cached)."""
        with self._lock:
            if intrinsics not in self._rays:
                self._rays[intrinsics] = ray_directions(intrinsics).reshape(-1, 3)
            return self._rays[intrinsics]

    def cast(self, T_ct_cam: np.ndarray, intrinsics: Intrinsics) -> dict:
        """Open3D's raw answer (``t_hit``, ``primitive_ids``, ``primitive_uvs``,
        ``primitive_normals``) for the camera's rays, as numpy arrays: the floor of
        :meth:`render`'s time."""
        import open3d as o3d

        T = np.asarray(T_ct_cam, np.float32)
        d_ct = _apply(T[:3, :3], self.rays(intrinsics))
        rays = np.empty((len(d_ct), 6), np.float32)
        rays[:, :3] = T[:3, 3]
        rays[:, 3:] = d_ct
        # from_numpy shares the buffer: Tensor(rays) copies it element by element, ~50 ms at
        # 960×270, as long as the cast itself on 2 cores.
        ans = self.scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
        return {k: ans[k].numpy() for k in ("t_hit", "primitive_ids", "primitive_uvs",
                                            "primitive_normals")}

    def render(self, T_ct_cam: np.ndarray, intrinsics: Intrinsics, *,
               vertex_rgb: np.ndarray | None = None, shading: Shading = "headlight",
               light: Headlight = Headlight()) -> Rendering:
        """The colon as the camera ``T_ct_cam`` sees it.

        Args:
            T_ct_cam: (4, 4) camera → CT (rigid: :func:`registered_camera`).
            intrinsics: the frame's (the processed frames' for a side-by-side).
            vertex_rgb: (V, 3) uint8 sRGB per-vertex colours (the σ heatmap), interpolated
                barycentrically over the hit triangle and lit like albedo; None = plain mucosa.
            shading: ``headlight``: the scope's light (:class:`Headlight`), the wall darkens
                with distance as in the real frame; ``flat``: cos(incidence) only, no distance
                falloff or vignetting, so far wall stays readable (for the σ colours).
        """
        if shading not in SHADINGS:
            raise InputError("shading", f"unknown shading {shading!r}; valid: {', '.join(SHADINGS)}")
        if vertex_rgb is not None:
            vertex_rgb = np.asarray(vertex_rgb)
            if vertex_rgb.shape != (len(self.vertices), 3):
                raise InputError("vertex_rgb", f"must be ({len(self.vertices)}, 3) colours, got "
                                 f"{vertex_rgb.shape}")
        h, w = intrinsics.height, intrinsics.width
        ans = self.cast(T_ct_cam, intrinsics)
        t = ans["t_hit"]
        hit = np.isfinite(t)
        n_px = h * w
        depth = np.where(hit, t, np.nan).astype(np.float32)
        normals = np.full((n_px, 3), np.nan, np.float32)
        shade = np.zeros(n_px, np.float32)
        rgb_lin = np.zeros((n_px, 3), np.float32)
        if hit.any():
            fid = ans["primitive_ids"][hit].astype(np.int64)
            bary = _barycentric(ans["primitive_uvs"][hit])
            tri = self.faces[fid]
            if self.vertex_normals is not None:
                n = interpolate(self.vertex_normals, tri, bary)
            else:
                n = ans["primitive_normals"][hit].astype(np.float32)
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            normals[hit] = n
            d_cam = self.rays(intrinsics)[hit]
            R = np.asarray(T_ct_cam, np.float32)[:3, :3]
            norm_d2 = np.einsum("ij,ij->i", d_cam, d_cam)
            # Two-sided: a camera a wrong registration puts outside the colon still sees the
            # wall, from behind, instead of a black frame that says nothing.
            cos_i = np.abs(np.einsum("ij,ij->i", _apply(R.T, n), d_cam)) / np.sqrt(norm_d2)
            if shading == "headlight":
                # The light sits at the tip (1/d², d = t·|d_cam|); off-axis falloff cos^p with
                # cos = 1/|d_cam| for z = 1 rays.
                cos_i *= norm_d2 ** (-light.falloff_power / 2) / (t[hit] ** 2 * norm_d2)
                cos_i *= _vignette(d_cam, intrinsics, light.vignetting)
            shade[hit] = cos_i
            if vertex_rgb is None:
                albedo = np.asarray(light.albedo_rgb, np.float32)
            else:
                albedo = interpolate(_srgb_to_linear(vertex_rgb), tri, bary)
            lit = albedo * cos_i[:, None]
            # The scope's automatic gain: the median green of the lit pixels to target_median.
            green = lit[:, 1]
            med = float(np.median(green[green > 0])) if np.any(green > 0) else 1.0
            rgb_lin[hit] = lit * (light.target_median / max(med, 1e-12))
        image = _expose(rgb_lin, light)
        return Rendering(image_rgb=image.reshape(h, w, 3), depth_mm=depth.reshape(h, w),
                         normals=normals.reshape(h, w, 3), hit=hit.reshape(h, w),
                         shading=shade.reshape(h, w))


def interpolate(vertex_values: np.ndarray, triangles: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of per-vertex values at hit points.

    Args:
        vertex_values: (V, C) values (colours, normals).
        triangles: (N, 3) vertex indices of the hit triangles.
        bary: (N, 3) weights of the triangles' corners (they sum to 1).

    Returns:
        (N, C) float32.
    """
    v = np.asarray(vertex_values, np.float32)
    return np.einsum("nk,nkc->nc", np.asarray(bary, np.float32), v[triangles])


def _apply(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, 3) rows ``R @ v_i``, as three axpys: a BLAS (N, 3) × (3, 3) product starts
    OpenBLAS's threads, which on 2 shared cores made it ~10× slower (FIELD_NOTES)."""
    R = np.asarray(R, np.float32)
    return v[:, :1] * R[:, 0] + v[:, 1:2] * R[:, 1] + v[:, 2:3] * R[:, 2]


def _barycentric(uv: np.ndarray) -> np.ndarray:
    """Open3D's ``primitive_uvs`` (u, v) → corner weights (1 − u − v, u, v): the hit point is
    ``(1 − u − v)·A + u·B + v·C`` of the triangle (A, B, C)."""
    u, v = uv[:, 0], uv[:, 1]
    return np.stack([1.0 - u - v, u, v], -1)


def _vignette(d_cam: np.ndarray, k: Intrinsics, strength: float) -> np.ndarray:
    """The phantom's vignetting 1 − strength·r², r in normalised image coordinates scaled so
    that r = 1 at the left and right edges (the phantom's r = distance / (W/2) in pixels,
    square pixels): the same at every field and resize of the frame."""
    x_edge = (k.width / 2.0) / k.fx
    r2 = (d_cam[:, 0] ** 2 + d_cam[:, 1] ** 2) / x_edge ** 2
    return np.clip(1.0 - strength * r2, 0.2, 1.0).astype(np.float32)


def _expose(rgb_lin: np.ndarray, light: Headlight) -> np.ndarray:
    """Linear radiance after gain → uint8 sRGB-ish: the phantom's soft knee and gamma."""
    x = 1.0 - np.exp(-light.knee * np.clip(rgb_lin, 0.0, None))
    return np.round(x ** (1.0 / light.gamma) * 255.0).astype(np.uint8)


def _srgb_to_linear(rgb_u8: np.ndarray) -> np.ndarray:
    c = np.asarray(rgb_u8, np.float32) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


# ----- the sweep and its frames -----

@dataclasses.dataclass(frozen=True)
class Sweep:
    """The OC sweep as the reconstruction saw it.

    Attributes:
        T_oc_cam: (N, 4, 4) camera → OC world of every kept frame (recon/poses.txt).
        intrinsics: pinhole intrinsics of the processed frames (field, resize, undistortion
            done): the size :func:`frame_image` returns and the renderings must have.
        indices: (N,) int64 index of each kept frame in ``source``.
        source: the video file or image folder the frames come from, or None when it is not
            found or not readable (then only the renderings can be shown).
        upper_field: whether the reconstruction kept the upper field (rows 0, 2, ...).
        scale: (sx, sy) resize after the field.
        full_intrinsics: the full-resolution intrinsics with their distortion (the case's
            intrinsics file), or None: then the frames are fielded and resized but not
            undistorted (a note says so when it matters).
        notes: what was not found or not read, and what is not shown because of it.
    """

    T_oc_cam: np.ndarray
    intrinsics: Intrinsics
    indices: np.ndarray
    source: Path | None
    upper_field: bool
    scale: tuple[float, float]
    full_intrinsics: Intrinsics | None = None
    notes: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.T_oc_cam)

    def T_ct_cam(self, T_ct_oc: np.ndarray, j: int) -> np.ndarray:
        """(4, 4) frame ``j``'s camera placed in CT by ``T_ct_oc`` (:func:`registered_camera`)."""
        return registered_camera(T_ct_oc, self.T_oc_cam[self._check(j)])

    def _check(self, j: int) -> int:
        if not 0 <= int(j) < len(self):
            raise InputError("frame", f"index {j} outside the sweep's {len(self)} frames (0–{len(self) - 1})")
        return int(j)


def load_sweep(result) -> Sweep:
    """The sweep of a result folder (a path, or a :class:`viewer.data.ResultData`).

    Reads recon/poses.txt and recon/reconstruction.json; the frames' source is the recorded
    one, else the case's (``run.json``'s ``case`` and its ``frames`` input), read only where
    the viewer may read (:class:`viewer.data.Readable`: the result folder and its case).

    Raises:
        InputError: no recon/ folder, poses or reconstruction record, or a record whose frames
            do not match the poses.
    """
    from colonmatch.io.intrinsics import read_intrinsics
    from colonmatch.io.trajectory import read_tum
    from colonmatch.recon.frames import processed_intrinsics
    from colonmatch.recon.record import load_recon_record
    from colonmatch.viewer.data import Readable, case_dir, find_result

    root = getattr(result, "root", result)
    paths = find_result(root)
    if paths.recon is None:
        raise InputError(Path(root), "no recon/ folder: no OC sweep to render from")
    notes: list[str] = []
    readable = Readable((paths.result_dir.resolve(),))
    case = case_dir(paths, notes)
    if case is not None:
        readable = Readable(readable.roots + (case,))
    poses = paths.recon / "poses.txt"
    if not poses.is_file():
        raise InputError(poses, "missing: the OC cameras are needed to render from them")
    _, T_oc_cam = read_tum(poses)
    record = load_recon_record(paths.recon)
    k = record.intrinsics
    frames = record.frames or {}
    fs = (record.settings or {}).get("frames", {})
    step = int(fs.get("step", 1) or 1)
    first = int(frames.get("first_index", 0) or 0)
    n = len(T_oc_cam)
    if frames.get("n") not in (None, n):
        raise InputError(paths.recon / "reconstruction.json",
                         f"records {frames['n']} frames but poses.txt has {n} poses")
    indices = first + step * np.arange(n, dtype=np.int64)
    upper = frames.get("scan", "interlaced" if fs.get("upper_field", True) else "progressive")
    upper_field = upper == "interlaced"
    scale = tuple(float(v) for v in (fs.get("scale") or ((0.5, 1.0) if upper_field else (0.5, 0.5))))

    run_inputs: dict = {}
    if case is not None:
        from colonmatch.scoring.store import load_run_record

        try:
            run_inputs = load_run_record(paths.result_dir).inputs or {}
        except InputError as exc:
            notes.append(f"{exc}: the case's frames are not looked for")
    candidates = [record.path("source", paths.recon)]
    if case is not None:
        if isinstance(run_inputs.get("frames"), str):
            candidates.append(case / run_inputs["frames"])
        candidates += [case / "video.mp4", case / "frames"]
    source = None
    for c in dict.fromkeys(p for p in candidates if p is not None):
        if not c.exists():
            continue
        if not readable.allows(c):
            notes.append(readable.outside(c, "the real frames are not shown"))
            continue
        source = c
        break
    if source is None:
        notes.append("the frames' source is not found: only the renderings are shown")

    full = None
    kfile = run_inputs.get("intrinsics") if case is not None else None
    if isinstance(kfile, str) and (case / kfile).is_file() and readable.allows(case / kfile):
        try:
            full = read_intrinsics(case / kfile)
        except InputError as exc:
            notes.append(f"{exc}: the frames are not undistorted")
    if full is not None:
        from colonmatch.recon.frames import FrameSettings

        kp = processed_intrinsics(full, FrameSettings(upper_field=upper_field, scale=scale))
        if (kp.width, kp.height) != (k.width, k.height) or not np.isclose(kp.fx, k.fx, rtol=1e-6):
            notes.append("the case's intrinsics do not give the reconstruction's: the frames "
                         "are not undistorted")
            full = None
    return Sweep(T_oc_cam=T_oc_cam, intrinsics=k, indices=indices, source=source,
                 upper_field=upper_field, scale=scale, full_intrinsics=full, notes=tuple(notes))


def frame_image(raw: np.ndarray, sweep: Sweep) -> np.ndarray:
    """A raw frame as the reconstruction saw it, in colour: (H, W, 3) uint8 RGB at
    ``sweep.intrinsics``' size.

    The same steps as ``colonmatch.recon.frames`` (upper field, area resize, undistortion to
    the same K) but on the colour image, not its gray. A frame already at the processed size
    is taken as processed.

    Args:
        raw: (H, W, 3) BGR or (H, W) gray, as ``iter_raw_frames`` yields it.
    """
    import cv2

    from colonmatch.recon.frames import processed_intrinsics, undistort_maps

    img = np.asarray(raw)
    if img.dtype != np.uint8:
        img = cv2.convertScaleAbs(img, alpha=255.0 / max(float(img.max()), 1.0))
    img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB) if img.ndim == 2 else img[..., ::-1]
    k = sweep.intrinsics
    if img.shape[:2] == (k.height, k.width):
        return np.ascontiguousarray(img)
    if sweep.upper_field:
        img = img[0::2]
    img = cv2.resize(np.ascontiguousarray(img), (k.width, k.height), interpolation=cv2.INTER_AREA)
    if sweep.full_intrinsics is not None:
        from colonmatch.recon.frames import FrameSettings

        kp = processed_intrinsics(sweep.full_intrinsics,
                                  FrameSettings(upper_field=sweep.upper_field, scale=sweep.scale))
        maps = undistort_maps(kp)
        if maps is not None:
            img = cv2.remap(img, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.ascontiguousarray(img)


class FrameReader:
    """The processed frames of a sweep by their position ``j``, decoded on demand.

    A video is streamed forward (``iter_raw_frames``): a request at or after the stream's
    position continues it, one before restarts it there, so a slider moved forward decodes
    each frame once. The last ``cache_frames`` processed frames are kept (an LRU; 960×270 RGB
    is 0.8 MB). Safe to call from several threads (one decode at a time).
    """

    def __init__(self, sweep: Sweep, *, cache_frames: int = 64):
        if sweep.source is None:
            raise InputError("frames", "the sweep has no frame source: " + "; ".join(sweep.notes))
        self.sweep = sweep
        self.cache_frames = max(1, int(cache_frames))
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._stream = None
        self._next_j = 0            # the stream's next kept frame
        self._lock = threading.Lock()

    def __call__(self, j: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB of frame ``j`` (:func:`frame_image`)."""
        j = self.sweep._check(j)
        with self._lock:
            if j in self._cache:
                self._cache.move_to_end(j)
                return self._cache[j]
            if self._stream is None or j < self._next_j:
                self._open(j)
            while True:
                try:
                    f = next(self._stream)
                except StopIteration:
                    self._stream = None
                    raise InputError(self.sweep.source, f"ends before frame {self.sweep.indices[j]}"
                                     " that the reconstruction used") from None
                at = self._next_j
                self._next_j += 1
                if f.index != self.sweep.indices[at]:
                    raise InputError(self.sweep.source, f"frame {f.index} where the "
                                     f"reconstruction had {self.sweep.indices[at]}")
                img = self._put(at, frame_image(f.image, self.sweep))
                if at == j:
                    return img

    def _open(self, j: int) -> None:
        from colonmatch.recon.frames import iter_raw_frames

        step = int(self.sweep.indices[1] - self.sweep.indices[0]) if len(self.sweep) > 1 else 1
        self._stream = iter_raw_frames(self.sweep.source, start=int(self.sweep.indices[j]),
                                       step=step)
        self._next_j = j

    def _put(self, j: int, img: np.ndarray) -> np.ndarray:
        self._cache[j] = img
        self._cache.move_to_end(j)
        while len(self._cache) > self.cache_frames:
            self._cache.popitem(last=False)
        return img


# ----- comparing the real frame and the rendering -----

@dataclasses.dataclass(frozen=True)
class LineUp:
    """How well a rendering lines up with the real frame (:func:`lineup`).

    Attributes:
        ncc: normalised cross-correlation of the band-passed luminances, in [−1, 1].
        hit_fraction: of the compared pixels, those where the rendering hit the wall (low
            when a wrong registration put the camera outside the colon, looking away).
        n_pixels: pixels compared.
    """

    ncc: float
    hit_fraction: float
    n_pixels: int


def lineup(real_rgb: np.ndarray, rendering: Rendering, *, valid: np.ndarray | None = None,
           sigma_frac: float = 0.02, background_frac: float = 0.1) -> LineUp:
    """The line-up figure of a real frame and the rendering from its registered camera.

    Under the scope's own light the picture's low frequencies are geometry: near wall is
    bright, the lumen ahead dark (1/d²), a fold or a polyp facing the tip brighter than wall
    seen edge-on. Both luminances are band-passed: a Gaussian blur (σ = ``sigma_frac`` × width)
    removes the mucosa's texture and vessels, which the CTC cannot see, and subtracting a wide
    blur (σ = ``background_frac`` × width) removes the frame-wide falloff that every view down
    a tube shares (on the phantom it let a wrong view along the same colon reach 0.88 when
    low-passed only). The normalised cross-correlation of the two is invariant to the exposures'
    gain and offset. Pixels where the rendering hits nothing count as black, as the far lumen
    is in the frame. On the phantom (tests/test_viewer_endoscopy.py) the right patch gives
    0.91–0.97 on every frame; wrong patches (the other polyp, far and random wall) at most
    0.76 on a frame and 0.59 averaged over the frames (0.43 over all of them): judge a
    registration by its mean over a few frames of the sweep, not by a single frame.

    Args:
        real_rgb: (H, W, 3) uint8 frame (:func:`frame_image`).
        rendering: at the same size.
        valid: (H, W) bool pixels to compare (e.g. not the scope's border); None = all.
    """
    real = np.asarray(real_rgb)
    h, w = rendering.hit.shape
    if real.shape[:2] != (h, w):
        raise InputError("real_rgb", f"is {real.shape[1]}×{real.shape[0]}, the rendering {w}×{h}")
    mask = np.ones((h, w), bool) if valid is None else np.asarray(valid, bool)
    return LineUp(ncc=image_lineup(real, rendering.image_rgb, valid=mask, sigma_frac=sigma_frac,
                                   background_frac=background_frac),
                  hit_fraction=float(rendering.hit[mask].mean()) if mask.any() else 0.0,
                  n_pixels=int(mask.sum()))


def image_lineup(real_rgb: np.ndarray, virtual_rgb: np.ndarray, *,
                 valid: np.ndarray | None = None, sigma_frac: float = 0.02,
                 background_frac: float = 0.1) -> float:
    """:func:`lineup`'s figure from the two images alone (what a browser shows): the
    normalised cross-correlation of their band-passed luminances over ``valid`` pixels."""
    import cv2

    real, virtual = np.asarray(real_rgb), np.asarray(virtual_rgb)
    if real.shape[:2] != virtual.shape[:2]:
        raise InputError("virtual_rgb", f"is {virtual.shape[1]}×{virtual.shape[0]}, the frame "
                         f"{real.shape[1]}×{real.shape[0]}")
    h, w = real.shape[:2]
    mask = np.ones((h, w), bool) if valid is None else np.asarray(valid, bool)

    def band(rgb):
        lum = _luminance(rgb)
        return (cv2.GaussianBlur(lum, (0, 0), max(0.5, sigma_frac * w))
                - cv2.GaussianBlur(lum, (0, 0), max(1.0, background_frac * w)))

    return _ncc(band(real), band(virtual), mask)


@dataclasses.dataclass(frozen=True)
class DepthAgreement:
    """Rendered depth against the frame's known depth (:func:`depth_agreement`).

    Attributes:
        median_rel_error: median |d_rendered − d_true| / d_true over pixels where both have
            a depth (NaN when there is none).
        compared_fraction: of the pixels with a true depth, those the rendering has too.
    """

    median_rel_error: float
    compared_fraction: float


def depth_agreement(depth_mm: np.ndarray, depth_true_mm: np.ndarray) -> DepthAgreement:
    """Median relative depth error of a rendering against a known depth map of the frame
    (a phantom's ``depth_gt/NNNNNN.npy``, or a reconstruction's depth × its scale), both
    z-depths in mm at the same pixels (NaN = none)."""
    d = np.asarray(depth_mm, np.float64)
    t = np.asarray(depth_true_mm, np.float64)
    if d.shape != t.shape:
        raise InputError("depth_true_mm", f"is {t.shape}, the rendering's depth {d.shape}")
    true = np.isfinite(t) & (t > 0)
    both = true & np.isfinite(d)
    if not both.any():
        return DepthAgreement(float("nan"), 0.0)
    rel = np.abs(d[both] - t[both]) / t[both]
    return DepthAgreement(float(np.median(rel)), float(both.sum() / true.sum()))


def _luminance(rgb: np.ndarray) -> np.ndarray:
    x = np.asarray(rgb, np.float32)
    return (0.299 * x[..., 0] + 0.587 * x[..., 1] + 0.114 * x[..., 2]).astype(np.float32)


def _ncc(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    x = a[mask].astype(np.float64)
    y = b[mask].astype(np.float64)
    if len(x) < 2:
        return float("nan")
    x -= x.mean()
    y -= y.mean()
    den = np.sqrt((x * x).sum() * (y * y).sum())
    return float((x * y).sum() / den) if den > 0 else 0.0


# ----- showing them together -----

def blend(real: np.ndarray, virtual: np.ndarray, alpha: float) -> np.ndarray:
    """(H, W, 3) uint8 ``(1 − alpha)·real + alpha·virtual``; alpha 0 = the real frame."""
    a = float(np.clip(alpha, 0.0, 1.0))
    r, v = _same_size(real, virtual)
    return np.round((1.0 - a) * r.astype(np.float32) + a * v.astype(np.float32)).astype(np.uint8)


def flicker(real: np.ndarray, virtual: np.ndarray, tick: int) -> np.ndarray:
    """The image to show at ``tick`` of a flicker (a GUI timer counts ticks): the real frame
    on even ticks, the rendering on odd ones. Misalignment shows as motion."""
    r, v = _same_size(real, virtual)
    return v if int(tick) % 2 else r


def side_by_side(real: np.ndarray, virtual: np.ndarray, *, gap_px: int = 4) -> np.ndarray:
    """One (H, 2W + gap, 3) uint8 image: the real frame left, the rendering right (for the
    PNG export). The rendering is resized to the frame's size when they differ."""
    r, v = _same_size(real, virtual)
    gap = np.zeros((r.shape[0], max(0, int(gap_px)), 3), np.uint8)
    return np.concatenate([r, gap, v], axis=1)


def _same_size(real: np.ndarray, virtual: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    r, v = _rgb(real, "real"), _rgb(virtual, "virtual")
    if v.shape[:2] != r.shape[:2]:
        v = cv2.resize(v, (r.shape[1], r.shape[0]), interpolation=cv2.INTER_AREA)
    return r, v


def _rgb(img: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise InputError(name, f"must be an (H, W, 3) uint8 image, got {a.shape} {a.dtype}")
    return a
