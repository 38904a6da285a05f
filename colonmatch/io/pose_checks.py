"""Plausibility of given poses: a rigid transform, a hand-eye transform within one scope tip,
a trajectory and a depth range in the scale a colonoscope moves and sees at (millimetres).

A trajectory read in the wrong unit (mm as m, m as mm) is off by 1000, far outside both
bounds: refused here with the unit to try, before any reconstruction runs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from colonmatch.errors import InputError

# A rotation whose columns are orthonormal to this is a rotation written with ~7 digits; a
# hand-eye calibration printed with fewer digits should be re-orthonormalised by its maker.
RIGID_TOL = 1e-6
# A hand-eye transform joins an EM sensor to the camera in the same scope tip: the camera
# centre lies a few mm to a few cm from the sensor, never 10 cm away.
MAX_HAND_EYE_MM = 100.0
# What a colonoscope's poses can be, in mm: the camera stays inside one patient (a colon's
# whole course spans well under 1 m), and it sees the wall 5-100 mm away. A trajectory read in
# the wrong unit (mm as m, m as mm) is off by 1000, far outside both.
MAX_CAMERA_SPAN_MM = 2000.0
DEPTH_PLAUSIBLE_MM = (1.0, 2000.0)      # the far end of the depth range must lie in these


def check_rigid(T, *, source: str | Path) -> np.ndarray:
    """A 4×4 rigid transform as float64; InputError naming ``source`` otherwise.

    Rigid: finite, rotation orthonormal within :data:`RIGID_TOL` with determinant +1 (not a
    reflection), last row exactly ``0 0 0 1``.
    """
    try:
        M = np.array(T, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(source, "expected a 4x4 matrix of numbers") from None
    if M.shape != (4, 4):
        raise InputError(source, f"expected a 4x4 matrix, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise InputError(source, "holds NaN or infinite values")
    if np.max(np.abs(M[3] - [0, 0, 0, 1])) > 1e-12:
        hint = " (transposed? the translation goes in the last column)" \
            if np.any(M[3, :3]) and not np.any(M[:3, 3]) else ""
        raise InputError(source, f"last row must be 0 0 0 1, got "
                         f"{' '.join(f'{v:g}' for v in M[3])}{hint}")
    R = M[:3, :3]
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if err > RIGID_TOL:
        raise InputError(source, f"not a rigid transform: the rotation part is not orthonormal "
                         f"(|RᵀR − I| up to {err:.2g}, tolerance {RIGID_TOL:g}); scale or "
                         "shear are not allowed")
    if np.linalg.det(R) < 0:
        raise InputError(source, "not a rigid transform: the rotation part is a reflection "
                         "(determinant −1)")
    return M


def check_hand_eye(T, *, source: str | Path) -> np.ndarray:
    """A hand-eye transform ``T_sensor_cam``: rigid (:func:`check_rigid`), its translation
    (the camera centre in the sensor's frame, mm) shorter than :data:`MAX_HAND_EYE_MM`."""
    M = check_rigid(T, source=source)
    t = M[:3, 3]
    big = float(np.max(np.abs(t)))
    d = big * float(np.linalg.norm(t / big)) if big > 0 else 0.0     # 1e300 does not overflow
    if d >= MAX_HAND_EYE_MM:
        raise InputError(source, f"the hand-eye translation is {d:.3g} mm long: the camera and "
                         f"the EM sensor share the scope tip, less than {MAX_HAND_EYE_MM:g} mm "
                         "apart (the translation is in mm, whatever --poses-units)")
    return M


def check_pose_scale(T_world_cam: np.ndarray, *, source: str | Path, units: str = "mm") -> None:
    """Refuse metric camera poses (mm) that no colonoscope takes: cameras spread over more
    than :data:`MAX_CAMERA_SPAN_MM` (the file's unit is wrong: mm read as m, or not a
    colonoscope's trajectory).

    Args:
        units: the unit the file was read in (named in the message).
    """
    c = np.asarray(T_world_cam, dtype=np.float64)[:, :3, 3]
    span = float(np.linalg.norm(np.ptp(c, axis=0)))
    if span > MAX_CAMERA_SPAN_MM:
        raise InputError(source, f"read in {units} (--poses-units {units}), the cameras span "
                         f"{_length(span)}: a colonoscope stays inside the patient (less than "
                         f"{_length(MAX_CAMERA_SPAN_MM)}){_unit_hint(units)}")


def check_depth_scale(depth_range_mm: tuple[float, float], *, source: str | Path,
                      units: str = "mm") -> None:
    """Refuse a depth range that metric poses imply and no colonoscope sees (the wall lies
    5-100 mm away): its far end outside :data:`DEPTH_PLAUSIBLE_MM`."""
    near, far = depth_range_mm
    lo, hi = DEPTH_PLAUSIBLE_MM
    if not lo <= far <= hi:
        raise InputError(source, f"read in {units} (--poses-units {units}), these poses put the "
                         f"wall {_length(near)} to {_length(far)} from the camera: a colonoscope "
                         f"sees it 5-100 mm away{_unit_hint(units, small=far < lo)}")


def _length(mm: float) -> str:
    return f"{mm / 1000:.3g} m" if mm >= 1000 else f"{mm:.3g} mm"


def _unit_hint(units: str, *, small: bool = False) -> str:
    other = "m" if units == "mm" else "mm"
    if (units == "m") == small:         # m read as m and still too small, or the other way
        return "; is it a colonoscope's trajectory?"
    return f"; is the trajectory in {other}? (--poses-units {other})"
