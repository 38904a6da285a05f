"""The examples the README names run, as a user would run them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_phantom_pictures(small_paper_case, tmp_path):
    r = subprocess.run([sys.executable, str(EXAMPLES / "01_phantom_pictures.py"), str(small_paper_case),
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    for name in ("contact_sheet.png", "phantom_mesh.png"):
        assert (tmp_path / name).stat().st_size > 20_000
