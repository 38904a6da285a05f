"""A phantom case dressed as a researcher's own recording: what `colonmatch run` meets in a lab.

``make_user_case(phantom_dir, out_dir)`` turns a folder written by ``colonmatch phantom`` into
the inputs a user brings, with the truth kept apart (``out_dir/../truth_<name>.json``):

- ``video.mp4``: the sweep re-encoded inside a larger black frame with a rounded (octagonal)
  image area, as a scope processor shows it, and burnt-in text (a clock in the corner over
  the image, the processor name in the border), as recorders capture it.
- ``intrinsics.json``: the phantom camera's, shifted to the padded frame (what a checkerboard
  calibration of the full recorded frame gives).
- ``em_tracker.txt``: an electromagnetic sensor's poses at 100 Hz in TUM format, in metres,
  on the video's clock, starting before and ending after the video; the sensor sits behind
  the tip: ``T_world_cam = T_world_sensor @ T_sensor_cam`` with ``T_sensor_cam.txt`` (4×4, mm).
- ``ct_dicom/``: one folder with two CT series of the same slice count, as a CTC study holds
  them: supine (the phantom's CT) and "prone" (the same volume turned 180° about the table
  axis, on the same grid: the polyps are elsewhere in it).
- ``polyps.mrk.json``: the polyps as a 3D Slicer point list, in RAS as Slicer saves them.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import cv2
import numpy as np

from colonmatch.io.atomic import atomic_dir
from colonmatch.io.ct import read_ct, write_dicom_series
from colonmatch.io.intrinsics import read_intrinsics, write_intrinsics
from colonmatch.io.trajectory import write_tum

POSE_RATE_HZ = 100.0


@dataclasses.dataclass(frozen=True)
class UserCaseSettings:
    """How the recording is dressed. Borders in pixels of the recorded frame.

    ``border_px`` is (left, top, right, bottom); top and bottom are even so that the fields of
    an interlaced video stay fields.
    """

    border_px: tuple[int, int, int, int] = (96, 24, 64, 20)
    corner_cut_px: int = 28            # the octagon's cut corners of the image area
    clock_text: str = "10:42:17"
    processor_text: str = "CV-190  EVIS"
    # The EM sensor 6 mm behind the optics, tilted 20 degrees about the camera's x axis.
    sensor_offset_mm: tuple[float, float, float] = (0.0, 2.0, -6.0)
    sensor_tilt_deg: float = 20.0
    pose_lead_s: float = 0.4           # sensor samples before the first / after the last frame
    pose_phase_s: float = 0.0037       # the tracker samples off the frame instants


def T_sensor_cam_of(s: UserCaseSettings) -> np.ndarray:
    a = np.radians(s.sensor_tilt_deg)
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]]
    T[:3, 3] = s.sensor_offset_mm
    return T


def make_user_case(phantom_dir: str | Path, out_dir: str | Path, *,
                   settings: UserCaseSettings = UserCaseSettings(),
                   overwrite: bool = False) -> Path:
    """Write the user-style case; returns the path of the truth JSON kept beside it.

    Args:
        phantom_dir: a folder ``colonmatch phantom`` wrote (its truth.json and video).
    """
    from data_tools.phantom.geometry import make_colon
    from data_tools.phantom.settings import PhantomSettings
    from data_tools.phantom.sweep import sweep_poses

    phantom_dir, out_dir = Path(phantom_dir), Path(out_dir)
    truth = json.loads((phantom_dir / "truth.json").read_text(encoding="utf-8"))
    fields = json.loads((phantom_dir / "phantom.json").read_text(encoding="utf-8"))
    ph = PhantomSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})
    left, top, right, bottom = settings.border_px
    if top % 2 or bottom % 2:
        raise ValueError("top and bottom borders must be even (interlaced fields)")
    with atomic_dir(out_dir, overwrite=overwrite, command="user-case") as tmp:
        # The video inside the scope processor's frame, with burnt-in text.
        k = read_intrinsics(phantom_dir / "intrinsics.json")
        W, H = k.width + left + right, k.height + top + bottom
        _dress_video(phantom_dir / "video.mp4", tmp / "video.mp4", (W, H), settings, ph.fps)
        write_intrinsics(tmp / "intrinsics.json",
                         dataclasses.replace(k, width=W, height=H, cx=k.cx + left, cy=k.cy + top))
        # The EM sensor at 100 Hz, in metres, behind the tip.
        colon = make_colon(ph)
        n = ph.n_frames
        t_s = settings.pose_phase_s + np.arange(
            -settings.pose_lead_s, n / ph.fps + settings.pose_lead_s, 1.0 / POSE_RATE_HZ)
        T_world_cam = sweep_poses(colon, ph, np.clip(t_s, 0.0, None))
        T_sensor_cam = T_sensor_cam_of(settings)
        T_world_sensor = T_world_cam @ np.linalg.inv(T_sensor_cam)
        T_world_sensor_m = T_world_sensor.copy()
        T_world_sensor_m[:, :3, 3] /= 1000.0
        write_tum(tmp / "em_tracker.txt", t_s, T_world_sensor_m, what="T_world_sensor, m")
        np.savetxt(tmp / "T_sensor_cam.txt", T_sensor_cam, fmt="%.12g",
                   header="T_sensor_cam (4x4, mm): T_world_cam = T_world_sensor @ T_sensor_cam")
        # Two series in one DICOM folder: supine (this phantom) and prone (another colon).
        _two_series(tmp / "ct_dicom", read_ct(phantom_dir / "ct.nii.gz"))
        # The polyps as Slicer saves a point list: RAS.
        _write_slicer_points(tmp / "polyps.mrk.json", truth["polyps"])
    truth_path = out_dir.parent / f"truth_{out_dir.name}.json"
    truth_path.write_text(json.dumps({**truth, "supine_series": "supine",
                                      "T_sensor_cam": T_sensor_cam.tolist()}, indent=1) + "\n",
                          encoding="utf-8")
    return truth_path


def image_area_mask(size_wh: tuple[int, int], s: UserCaseSettings) -> np.ndarray:
    """(H, W) bool, True inside the octagonal image area of the recorded frame."""
    W, H = size_wh
    left, top, right, bottom = s.border_px
    x0, y0, x1, y1 = left, top, W - right - 1, H - bottom - 1
    c = s.corner_cut_px
    octagon = np.array([[x0 + c, y0], [x1 - c, y0], [x1, y0 + c], [x1, y1 - c], [x1 - c, y1],
                        [x0 + c, y1], [x0, y1 - c], [x0, y0 + c]], np.int32)
    mask = np.zeros((H, W), np.uint8)
    cv2.fillPoly(mask, [octagon], 1)
    return mask.astype(bool)


def _dress_video(src: Path, dst: Path, size_wh: tuple[int, int], s: UserCaseSettings,
                 fps: float) -> None:
    import imageio_ffmpeg

    from data_tools.video import h264_writer

    W, H = size_wh
    left, top, _, _ = s.border_px
    inside = image_area_mask(size_wh, s)
    reader = imageio_ffmpeg.read_frames(str(src), pix_fmt="rgb24")
    w, h = next(reader)["size"]
    writer = h264_writer(dst, (W, H), fps)
    for raw in reader:
        frame = np.zeros((H, W, 3), np.uint8)
        frame[top:top + h, left:left + w] = np.frombuffer(raw, np.uint8).reshape(h, w, 3)
        frame[~inside] = 0
        font = cv2.FONT_HERSHEY_SIMPLEX
        cv2.putText(frame, s.processor_text, (6, H - 6), font, 0.45, (235, 235, 235), 1,
                    cv2.LINE_AA)
        # The clock over the image's top-left corner, where recorders put it.
        cv2.putText(frame, s.clock_text, (left + 4, top + 16), font, 0.5, (255, 255, 255), 1,
                    cv2.LINE_AA)
        writer.send(np.ascontiguousarray(frame))
    writer.close()


def _two_series(folder: Path, supine) -> None:
    folder.mkdir()
    prone = dataclasses.replace(supine, hu_zyx=np.ascontiguousarray(supine.hu_zyx[:, ::-1, ::-1]))
    for name, ct, seed in (("supine", supine, 11), ("prone", prone, 12)):
        part = folder.parent / f".{name}"
        write_dicom_series(part, ct, series_uid_seed=seed, series_number=seed,
                           description=f"CTC {name}")
        for f in sorted(part.iterdir()):
            f.rename(folder / f"{name}_{f.name}")
        shutil.rmtree(part)


def _write_slicer_points(path: Path, polyps: list[dict]) -> None:
    points = []
    for i, p in enumerate(polyps):
        x, y, z = p["base_center"]                     # CT physical LPS mm
        points.append({"id": str(i + 1), "label": f"polyp {p['id']}",
                       "description": f"{p['diameter_mm']:g} mm",
                       "position": [-x, -y, z],          # LPS -> RAS
                       "orientation": [-1.0, -0.0, -0.0, -0.0, -1.0, -0.0, 0.0, 0.0, 1.0],
                       "selected": True, "locked": False, "visibility": True,
                       "positionStatus": "defined"})
    doc = {"@schema": "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/"
                      "Markups/Resources/Schema/markups-schema-v1.0.3.json#",
           "markups": [{"type": "Fiducial", "coordinateSystem": "RAS",
                        "coordinateUnits": "mm", "locked": False, "fixedNumberOfControlPoints": False,
                        "labelFormat": "%N-%d", "lastUsedControlPointNumber": len(points),
                        "controlPoints": points}]}
    path.write_text(json.dumps(doc, indent=4) + "\n", encoding="utf-8")
