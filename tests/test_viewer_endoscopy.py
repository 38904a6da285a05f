"""Virtual endoscopy (viewer/endoscopy.py, sweep.py, lineup.py): registered camera, ray-cast
rendering, line-up.

The unit tests need no run. The phantom tests (``slow``: a phantom and a run, ~1.5 min) check
on a phantom with ground-truth poses that the rendering from the matcher's winning patch
lines up with the real frames and their true depth, and that wrong patches do not.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from colonmatch.ctc.mesh import ColonMesh
from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics
from colonmatch.transforms import quat_to_R, registered_camera
from colonmatch.viewer.endoscopy import VirtualEndoscope, interpolate
from colonmatch.viewer.geometry import viewer_camera
from colonmatch.viewer.lineup import blend, depth_agreement, flicker, lineup, side_by_side

K_SMALL = Intrinsics(64, 48, 40.0, 40.0, 31.5, 23.5)

# Bounds on the phantom (640x180 paper phantom, 16 frames, --poses gt, matcher).
RIGHT_NCC_MIN = 0.80          # line-up NCC on every frame, measured 0.91-0.97 and 0.845-0.97 (two machines)
WRONG_NCC_MAX = 0.85          # on any frame of a wrong patch, measured <= 0.76
WRONG_MEAN_MAX = 0.65         # a wrong patch's mean over the frames, measured <= 0.59
MARGIN_MIN = 0.4              # right mean - mean over the wrong patches, measured 0.50
RIGHT_DEPTH_MAX = 0.03        # median relative depth error on every frame, measured <= 0.018
WRONG_DEPTH_MIN = 0.06        # a wrong patch's median over the frames, measured >= 0.11


def _rot(axis, angle_rad):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * K + (1 - np.cos(angle_rad)) * K @ K


def _plane(z_mm: float, half: float = 500.0):
    """A square in the plane z = z_mm, 2 triangles, normals toward -z (the camera)."""
    v = np.array([[-half, -half, z_mm], [half, -half, z_mm], [half, half, z_mm],
                  [-half, half, z_mm]], np.float32)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    n = np.tile(np.array([0, 0, -1], np.float32), (4, 1))
    return v, f, n


# ----- registered camera and viewer camera -----

def test_registered_camera_moves_the_centre_like_points_and_drops_the_scale():
    rng = np.random.default_rng(3)
    s, R, t = 2.5, _rot(rng.normal(size=3), 0.7), np.array([10.0, -4.0, 30.0])
    T_ct_oc = np.eye(4)
    T_ct_oc[:3, :3], T_ct_oc[:3, 3] = s * R, t
    T_oc_cam = np.eye(4)
    T_oc_cam[:3, :3], T_oc_cam[:3, 3] = _rot(rng.normal(size=3), 1.1), [3.0, 1.0, -2.0]
    T = registered_camera(T_ct_oc, T_oc_cam)
    np.testing.assert_allclose(T[:3, 3], s * R @ T_oc_cam[:3, 3] + t, atol=1e-9)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(T[:3, :3]), 1.0, atol=1e-9)
    np.testing.assert_allclose(T[:3, :3], R @ T_oc_cam[:3, :3], atol=1e-9)
    np.testing.assert_allclose(T[3], [0, 0, 0, 1])
    # A point seen by the OC camera at depth z lies, in CT, on the same ray at depth s*z.
    p_cam = np.array([0.2, -0.1, 1.0]) * 7.0
    p_ct = T_ct_oc[:3, :3] @ (T_oc_cam[:3, :3] @ p_cam + T_oc_cam[:3, 3]) + t
    q = T[:3, :3].T @ (p_ct - T[:3, 3])
    np.testing.assert_allclose(q, s * p_cam, atol=1e-9)


def test_viewer_camera_follows_opencv_axes_and_vertical_fov():
    R = _rot([0.3, 1.0, -0.2], 0.9)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [5.0, 6.0, 7.0]
    cam = viewer_camera(T, K_SMALL, look_distance_mm=10.0)
    w, x, y, z = cam.wxyz
    np.testing.assert_allclose(quat_to_R([x, y, z, w]), R, atol=1e-9)
    np.testing.assert_allclose(cam.position, [5, 6, 7])
    np.testing.assert_allclose(cam.look_at, T[:3, 3] + 10.0 * R[:, 2])
    np.testing.assert_allclose(cam.up_direction, -R[:, 1])
    assert cam.fov_y == pytest.approx(2 * np.arctan(24 / 40))


# ----- rendering -----

def test_plane_at_known_distance_gives_its_depth_everywhere():
    v, f, n = _plane(37.0)
    endo = VirtualEndoscope(ColonMesh(v, f, n))
    r = endo.render(np.eye(4), K_SMALL)
    assert r.hit.all()
    np.testing.assert_allclose(r.depth_mm, 37.0, rtol=1e-5)
    np.testing.assert_allclose(r.normals.reshape(-1, 3), [[0, 0, -1]] * r.hit.size, atol=1e-6)
    # The headlight: the centre (facing, on axis) is the brightest, the corners darker.
    lum = r.image_rgb.astype(float).mean(2)
    assert lum[23:25, 31:33].mean() > lum[0, 0] + 20
    # A camera turned and moved: z-depth of a tilted view of the plane, from its geometry.
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = _rot([1, 0, 0], 0.3), [0.0, 0.0, 10.0]
    r2 = endo.render(T, K_SMALL, shading="flat")
    from colonmatch.render.scope import ray_directions_cam

    d = ray_directions_cam(K_SMALL) @ T[:3, :3].T
    np.testing.assert_allclose(r2.depth_mm, (37.0 - 10.0) / d[..., 2], rtol=1e-4)


def test_nothing_hit_is_black_and_nan():
    v, f, n = _plane(-20.0)                   # behind the camera
    r = VirtualEndoscope(ColonMesh(v, f, n)).render(np.eye(4), K_SMALL)
    assert not r.hit.any() and np.isnan(r.depth_mm).all() and (r.image_rgb == 0).all()


def test_vertex_colours_interpolate_barycentrically():
    tri = np.array([[0, 1, 2]])
    vals = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    bary = np.array([[0.2, 0.3, 0.5], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(interpolate(vals, np.repeat(tri, 2, 0), bary), bary, atol=1e-7)
    # Rendered: a plane coloured red on its left and blue on its right, flat shading.
    v, f, n = _plane(30.0)
    rgb = np.array([[255, 0, 0], [0, 0, 255], [0, 0, 255], [255, 0, 0]], np.uint8)
    img = VirtualEndoscope(ColonMesh(v, f, n)).render(np.eye(4), K_SMALL, vertex_rgb=rgb,
                                           shading="flat").image_rgb.astype(int)
    left, right = img[:, 0], img[:, -1]
    assert (left[:, 0] > left[:, 2]).all() and (right[:, 2] > right[:, 0]).all()
    # At x = 0 the colour is half and half (barycentric, in linear light).
    mid = img[:, 31:33].reshape(-1, 3)
    assert np.abs(mid[:, 0] - mid[:, 2]).max() <= 4


def test_render_rejects_bad_arguments():
    v, f, n = _plane(30.0)
    endo = VirtualEndoscope(ColonMesh(v, f, n))
    with pytest.raises(InputError, match="shading"):
        endo.render(np.eye(4), K_SMALL, shading="phong")
    with pytest.raises(InputError, match="vertex_rgb"):
        endo.render(np.eye(4), K_SMALL, vertex_rgb=np.zeros((3, 3), np.uint8))
    with pytest.raises(InputError, match="faces"):
        ColonMesh(v, np.array([[0, 1, 9]]))


def test_depth_agreement_and_composites():
    t = np.full((4, 5), 20.0)
    t[0, 0] = np.nan
    d = t * 1.1
    d[1, 1] = np.nan
    a = depth_agreement(d, t)
    assert a.median_rel_error == pytest.approx(0.1)
    assert a.compared_fraction == pytest.approx(18 / 19)
    real = np.zeros((6, 8, 3), np.uint8)
    virt = np.full((3, 4, 3), 200, np.uint8)              # resized to the frame
    assert (blend(real, virt, 0.25) == 50).all()
    assert side_by_side(real, virt, gap_px=2).shape == (6, 18, 3)
    assert flicker(real, virt, 0) is not None and (flicker(real, virt, 1) == 200).all()


def test_lineup_prefers_the_true_pose_on_a_synthetic_tube():
    """A bumpy tube rendered from a pose stands in for the real frame: the same pose lines up
    (NCC ~ 1), a pose turned by 20 degrees does not."""
    th = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    z = np.linspace(0, 200, 120)
    Z, TH = np.meshgrid(z, th, indexing="ij")
    r = 25 + 4 * np.sin(Z / 9.0) * np.cos(3 * TH)
    V = np.stack([r * np.cos(TH), r * np.sin(TH), Z], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(len(z) - 1), np.arange(len(th)), indexing="ij")
    a, b = i * len(th) + j, i * len(th) + (j + 1) % len(th)
    F = np.concatenate([np.stack([a, a + len(th), b], -1).reshape(-1, 3),
                        np.stack([b, a + len(th), b + len(th)], -1).reshape(-1, 3)])
    endo = VirtualEndoscope(ColonMesh(V, F))
    K = Intrinsics(160, 45, 46.0, 46.0, 79.5, 22.0)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = _rot([1, 0, 0], 0.5), [0, 8, 40]
    frame = endo.render(T, K).image_rgb
    T_wrong = T.copy()
    T_wrong[:3, :3] = _rot([0, 1, 0], np.radians(20)) @ T[:3, :3]
    right, wrong = lineup(frame, endo.render(T, K)), lineup(frame, endo.render(T_wrong, K))
    assert right.ncc > 0.99 and wrong.ncc < right.ncc - 0.2


# ----- the phantom: right patch against wrong patches -----

@pytest.fixture(scope="module")
def phantom_run(sweep_case, tmp_path_factory):
    import shutil

    from colonmatch.run import RunSettings, run_case
    from colonmatch.viewer.data import load_result

    # The result beside its case, so that run.json names it (../case) and the viewer reads
    # the case's video: a case elsewhere is recorded by name only.
    base = tmp_path_factory.mktemp("endoscopy")
    case = Path(shutil.copytree(sweep_case, base / "case"))
    run_case(case, base / "result", settings=RunSettings(poses="gt", methods=("matcher",)),
             echo=lambda *a, **k: None)
    return case, base / "result", load_result(base / "result")


@pytest.mark.slow
def test_phantom_right_patch_lines_up_and_wrong_patches_do_not(phantom_run):
    from colonmatch.io.intrinsics import read_intrinsics
    from colonmatch.viewer.sweep import FrameReader, load_sweep

    case, out, data = phantom_run
    sweep = load_sweep(data)
    assert sweep.source is not None and (sweep.intrinsics.width, sweep.intrinsics.height) == (320, 90)
    reader = FrameReader(sweep)
    assert reader(3).shape == (90, 320, 3) and reader(3).dtype == np.uint8
    m = data.method("matcher")
    best = m.best
    assert data.polyp_ids[best] == data.target_polyp_id       # the matcher found the target
    other = int(np.flatnonzero((data.polyp_ids >= 0) & (data.polyp_ids != data.target_polyp_id))[0])
    far = int(np.argmax(np.linalg.norm(data.centers_mm - data.centers_mm[best], axis=1)))
    rng = np.random.default_rng(0)
    randoms = [int(p) for p in rng.choice(np.setdiff1d(np.arange(len(data.centers_mm)),
                                                       [best, other, far]), 4, replace=False)]
    endo = VirtualEndoscope(ColonMesh(data.vertices, data.faces, data.vertex_normals))
    k_gt = read_intrinsics(case / "intrinsics.json").upper_field()   # depth_gt's grid
    frames = [0, 5, 10, 15]
    figures = {}
    for name, p in [("right", best), ("other polyp", other), ("far wall", far)] + [
            (f"patch {q}", q) for q in randoms]:
        ncc, dep = [], []
        for j in frames:
            T = sweep.T_ct_cam(m.T_ct_oc[p], j)
            ncc.append(lineup(reader(j), endo.render(T, sweep.intrinsics)).ncc)
            truth = np.load(case / "depth_gt" / f"{sweep.indices[j]:06d}.npy")
            dep.append(depth_agreement(endo.render(T, k_gt).depth_mm, truth).median_rel_error)
        figures[name] = (np.array(ncc), np.array(dep))
        print(f"{name:12s} patch {p:3d}: line-up NCC {np.round(ncc, 3)}, "
              f"depth error {np.round(dep, 3)}")
    ncc_r, dep_r = figures.pop("right")
    assert ncc_r.min() >= RIGHT_NCC_MIN, ncc_r
    assert dep_r.max() <= RIGHT_DEPTH_MAX, dep_r
    for name, (ncc, dep) in figures.items():
        assert ncc.max() <= WRONG_NCC_MAX, (name, ncc)
        assert ncc.mean() <= WRONG_MEAN_MAX, (name, ncc)
        assert np.median(dep) >= WRONG_DEPTH_MIN, (name, dep)
    wrong_mean = np.mean([f[0].mean() for f in figures.values()])
    print(f"margin: right mean {ncc_r.mean():.3f} - wrong mean {wrong_mean:.3f}")
    assert ncc_r.mean() - wrong_mean >= MARGIN_MIN


@pytest.mark.slow
def test_phantom_render_time_at_the_frame_size(phantom_run):
    from colonmatch.viewer.sweep import load_sweep

    _, _, data = phantom_run
    sweep = load_sweep(data)
    endo = VirtualEndoscope(ColonMesh(data.vertices, data.faces, data.vertex_normals))
    T = sweep.T_ct_cam(data.method("matcher").T_ct_oc[data.method("matcher").best], 8)
    for k in (sweep.intrinsics, sweep.intrinsics.scaled(3, 3)):       # 320x90, 960x270
        endo.render(T, k)
        t0 = time.perf_counter()
        for _ in range(3):
            endo.render(T, k)
        ms = (time.perf_counter() - t0) / 3 * 1e3
        print(f"render {k.width}x{k.height}: {ms:.0f} ms")
        assert ms < 2000                 # interactive for a slider, on 2 shared cores


def test_sweep_and_frames_of_a_result_folder(tmp_path):
    from colonmatch.viewer.data import load_result
    from colonmatch.viewer.sweep import FrameReader, load_sweep
    from tests.fixtures.synthetic.result_dir import make_result_dir

    data = load_result(make_result_dir(tmp_path / "result", n_patches=20, n_frames=6).root)
    sweep = load_sweep(data)
    assert len(sweep) == 6 and sweep.source is not None
    np.testing.assert_array_equal(sweep.indices, np.arange(6))
    m = data.methods[0]
    np.testing.assert_allclose(sweep.T_ct_cam(m.T_ct_oc[m.best], 2),
                               registered_camera(m.T_ct_oc[m.best], data.camera.T_oc_cam[2]))
    reader = FrameReader(sweep, cache_frames=2)
    k = sweep.intrinsics
    later, first = reader(4), reader(0)              # forward, then back (a fresh stream)
    assert later.shape == first.shape == (k.height, k.width, 3) and later.dtype == np.uint8
    assert reader(0) is first                         # cached
    assert not np.array_equal(later, first)
    with pytest.raises(InputError, match="outside"):
        reader(6)
