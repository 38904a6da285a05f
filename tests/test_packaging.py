"""What a user installs and cites: declared dependencies used, version, licence, citation."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
# Distribution name -> the module it is imported as, where they differ.
IMPORT_NAME = {"open3d-cpu": "open3d", "scikit-image": "skimage", "opencv-python-headless": "cv2",
               "imageio-ffmpeg": "imageio_ffmpeg", "fast-simplification": "fast_simplification",
               "simpleitk": "SimpleITK"}


def _dist_name(requirement: str) -> str:
    return re.split(r"[<>=!~;\[ ]", requirement, maxsplit=1)[0].strip()


def _imported_modules() -> set[str]:
    pattern = re.compile(r"^\s*(?:from|import)\s+([A-Za-z_][A-Za-z0-9_]*)", re.MULTILINE)
    found: set[str] = set()
    for folder in ("colonmatch",):
        for f in (ROOT / folder).rglob("*.py"):
            found.update(pattern.findall(f.read_text(encoding="utf-8")))
    return found


@pytest.mark.parametrize("requirement", PYPROJECT["project"]["dependencies"])
def test_every_declared_dependency_is_imported(requirement):
    dist = _dist_name(requirement)
    module = IMPORT_NAME.get(dist.lower(), dist.replace("-", "_"))
    assert module in _imported_modules(), f"{dist} is declared but never imported"


def test_version_is_one_number():
    import colonmatch

    assert colonmatch.__version__ == PYPROJECT["project"]["version"]
    r = subprocess.run([sys.executable, "-m", "colonmatch", "--version"], capture_output=True,
                       text=True, encoding="utf-8", errors="replace", timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"colonmatch {colonmatch.__version__}"


def test_licence_file_is_the_declared_licence():
    assert PYPROJECT["project"]["license"] == "BSD-3-Clause"
    text = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert text.startswith("BSD 3-Clause License")
    assert "Neither the name of the copyright holder" in text


def test_citation_file_parses_and_cites_the_paper():
    yaml = pytest.importorskip("yaml")
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    assert cff["cff-version"] == "1.2.0"
    assert str(cff["version"]) == PYPROJECT["project"]["version"]
    paper = cff["preferred-citation"]
    assert paper["year"] == 2014 and paper["authors"][0]["family-names"] == "Roth"


def test_only_colonmatch_is_installed():
    """`pip install .` puts one top-level package into site-packages: no `viewer`, `tests`
    or `data_tools` beside it (generic names that collide with other projects)."""
    from setuptools import find_packages

    config = PYPROJECT["tool"]["setuptools"]["packages"]["find"]
    packages = find_packages(str(ROOT), include=config["include"], exclude=config.get("exclude", ()))
    assert "colonmatch" in packages and "colonmatch.viewer" in packages
    assert "colonmatch.phantom" in packages
    assert {p.split(".")[0] for p in packages} == {"colonmatch"}, packages
