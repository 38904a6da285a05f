"""Write the TUM pairs of this folder and evo's figures for them (not a test; needs evo).

Run from the repository root, with evo in a separate venv (never the project's):

    python3 -m venv /tmp/evo_venv && /tmp/evo_venv/bin/pip install evo
    .venv/bin/colonmatch phantom /tmp/h3_ph --size 480x270 --frames 16
    .venv/bin/colonmatch reconstruct /tmp/h3_ph/video.mp4 --intrinsics /tmp/h3_ph/intrinsics.json \
        --out /tmp/h3_rec
    .venv/bin/python tests/data/evo/make_fixtures.py /tmp/h3_ph /tmp/h3_rec /tmp/evo_venv/bin

Each pair NAME is NAME_gt.txt and NAME_est.txt; evo.json holds, per pair, evo's statistics
(from ``evo_ape tum NAME_gt.txt NAME_est.txt --align --correct_scale --save_results``, full
precision) and the table evo printed.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from colonmatch.io.trajectory import read_tum, write_tum
from colonmatch.transforms import look_at

HERE = Path(__file__).resolve().parent


def _rotation(axis, deg):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.radians(deg) * np.asarray(axis) / np.linalg.norm(axis)).as_matrix()


def _similar(T, s, R, t):
    """Poses moved by the similarity x -> s R x + t (rotations stay rotations)."""
    out = T.copy()
    out[:, :3, :3] = R @ T[:, :3, :3]
    out[:, :3, 3] = s * T[:, :3, 3] @ R.T + t
    return out


def helix(times):
    """A colonoscope-like withdrawal: 10 mm/s along z, 5 mm radius at 0.5 Hz, looking ahead."""
    p = np.column_stack([5 * np.cos(np.pi * times), 5 * np.sin(np.pi * times), 10 * times])
    ahead = np.column_stack([5 * np.cos(np.pi * (times + 0.3)), 5 * np.sin(np.pi * (times + 0.3)),
                             10 * (times + 0.3)])
    return np.stack([look_at(a, b, np.array([0.0, -1.0, 0.0])) for a, b in zip(p, ahead, strict=True)])


def pairs(case: Path, rec: Path):
    rng = np.random.default_rng(15)
    t_gt, T_gt = read_tum(case / "trajectory_gt.txt")
    _, T_tr = read_tum(rec / "poses.txt")
    # 1. The tracker's scale-free poses of the phantom, at the frames' times.
    yield "phantom_tracked", (t_gt, T_gt), (t_gt, T_tr)
    # 2. The truth moved by a similarity, with 0.3 mm noise, stamps jittered by up to 4 ms,
    #    two rows dropped.
    T = _similar(T_gt, 0.37, _rotation([1, 2, 3], 40), np.array([5.0, -2.0, 7.0]))
    T[:, :3, 3] += rng.normal(0, 0.3 * 0.37, (len(T), 3))
    keep = np.setdiff1d(np.arange(len(T)), [3, 11])
    yield "phantom_similar", (t_gt, T_gt), (t_gt[keep] + rng.uniform(-4e-3, 4e-3, len(keep)),
                                            T[keep])
    # 3. A 100 Hz tracker against 30 fps estimates (evo pairs each estimate with the nearest
    #    sample); estimates scaled by 2.5, rotated, noisy (0.5 mm), with a 25 ms-late start.
    t100 = np.arange(0, 2.0, 0.01)
    t30 = np.arange(0.025, 2.0, 1 / 30)
    T30 = _similar(helix(t30), 2.5, _rotation([0, 1, 0], -75), np.array([0.0, 30.0, -4.0]))
    T30[:, :3, 3] += rng.normal(0, 0.5 * 2.5, (len(T30), 3))
    yield "helix_100hz_vs_30fps", (t100, helix(t100)), (t30, T30)
    # 4. The other way round: the estimate is the denser one; truth samples more than
    #    t_max_diff from every estimate (after 1.5 s, and at 0.7 s) are left out.
    t_est = np.sort(rng.uniform(0.0, 1.5, 400))
    t_est = t_est[np.abs(t_est - 0.7) > 0.02]
    T_est = _similar(helix(t_est), 0.8, _rotation([1, 0, 1], 130), np.array([1.0, 2.0, 3.0]))
    T_est[:, :3, 3] += rng.normal(0, 0.2, (len(t_est), 3))
    t_sparse = np.arange(0.0, 2.0, 0.1)
    yield "helix_sparse_truth", (t_sparse, helix(t_sparse)), (t_est, T_est)


def main() -> None:
    case, rec, evo_bin = (Path(a) for a in sys.argv[1:4])
    out = {}
    for name, (t_a, T_a), (t_b, T_b) in pairs(case, rec):
        gt, est = HERE / f"{name}_gt.txt", HERE / f"{name}_est.txt"
        write_tum(gt, t_a, T_a)
        write_tum(est, t_b, T_b)
        with tempfile.TemporaryDirectory() as tmp:
            zpath = Path(tmp) / "res.zip"
            cmd = [str(evo_bin / "evo_ape"), "tum", gt.name, est.name, "--align",
                   "--correct_scale", "--save_results", str(zpath), "--no_warnings"]
            printed = subprocess.run(cmd, cwd=HERE, check=True, capture_output=True,
                                     text=True).stdout
            with zipfile.ZipFile(zpath) as z:
                stats = json.loads(z.read("stats.json"))
                info = json.loads(z.read("info.json"))
                arrays = {k: np.load(io.BytesIO(z.read(f"{k}.npy")))
                          for k in ("alignment_transformation_sim3", "timestamps")}
        out[name] = {"command": " ".join(["evo_ape", *cmd[1:6]]), "stats": stats,
                     "title": info.get("title"), "printed": printed,
                     "n_pairs": len(arrays["timestamps"]),
                     "timestamps": arrays["timestamps"].tolist(),
                     "alignment_sim3": arrays["alignment_transformation_sim3"].tolist()}
        print(name, len(arrays["timestamps"]), stats["rmse"])
    (HERE / "evo.json").write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
