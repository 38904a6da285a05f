"""Camera calibration from checkerboard views (``colonmatch calibrate``).

- :mod:`colonmatch.calib.fit`: the corners and Zhang's fit (:func:`calibrate`);
- :mod:`colonmatch.calib.views`: whether the views can determine the camera;
- :mod:`colonmatch.calib.files`: the intrinsics file it writes (:func:`calibrate_to_file`,
  :func:`convert_intrinsics`) and which ``--out`` it may replace.
"""

from colonmatch.calib.files import (
    calibrate_to_file,
    check_out_file,
    convert_intrinsics,
    is_colonmatch_intrinsics,
)
from colonmatch.calib.fit import CalibrationResult, CalibSettings, calibrate, parse_board
from colonmatch.calib.views import MAX_REL_STD, check_views, coverage, distinct_poses

__all__ = ["MAX_REL_STD", "CalibSettings", "CalibrationResult", "calibrate", "calibrate_to_file",
           "check_out_file", "check_views", "convert_intrinsics", "coverage", "distinct_poses",
           "is_colonmatch_intrinsics", "parse_board"]
