"""The score folder's results for 3D Slicer and ParaView: ``slicer/`` (docs/formats.md).

Entry point :func:`write_exports`, called by ``colonmatch score`` (``score_to_dir``, and so
by ``colonmatch run``) once the σ table is written. Every file but ``oc_cloud.vtp`` is in the
CT's physical frame (LPS, mm: what SimpleITK reports, what ITK, DICOM and Slicer's files
use), and none holds a timestamp or a path, so the same inputs give the same bytes:

- ``colon_sigma.vtp`` — the CTC mesh with σ per vertex for every method (point data
  ``sigma_{method}_mm``, interpolated from the patch σ by
  :func:`colonmatch.scoring.vertex_sigma.patch_interpolation`, as the viewer paints it).
- ``oc_cloud_{method}.ply`` and ``.vtp`` — the scored OC cloud carried into CT space by the
  method's ``T_ct_oc`` of its lowest-σ patch (the verdict's ``patch_id``); the .vtp with one
  vertex cell per point, which Slicer and ParaView need to draw a cloud.
- ``oc_cloud.vtp`` — the scored cloud in its own frame, for the transform below.
- ``transform_{method}.tfm`` / ``.json`` — that transform, for ITK and Slicer (the .tfm
  holds its inverse: ITK's resampling direction) and in plain JSON.
- ``candidates_{method}.mrk.json`` — the ``top_k`` lowest-σ patch centres as a Slicer
  markups point list (:func:`colonmatch.io.markups.write_markups`).

Slicer places the models right without asking: it reads the ``SPACE`` field-data string of a
.vtp and a ``SPACE=LPS`` comment of a .ply (``vtkMRMLModelStorageNode``; both are written).
"""

from __future__ import annotations

import html
import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from colonmatch.scoring.table import ScoreTable
from colonmatch.transforms import similarity_scale

EXPORT_DIR = "slicer"
TOP_K = 10
SPACE = "LPS"        # CT physical coordinates as SimpleITK gives them
FRAME = "CT physical LPS mm"


def write_exports(folder: str | Path, table: ScoreTable, *, cloud_path: str | Path,
                  ctc_dir: str | Path, top_k: int = TOP_K, cloud=None, colon=None) -> Path:
    """Write ``folder/slicer/`` for ``table`` (the caller makes ``folder`` atomic).

    Args:
        folder: the score folder being written.
        table: the σ table just written there.
        cloud_path: the OC cloud that was scored (any frame and scale).
        ctc_dir: the CTC folder; without its ``colon.ply`` no ``colon_sigma.vtp`` is written.
        top_k: candidates per method in the markups files.
        cloud, colon: the cloud (Open3D PointCloud) and the CTC mesh (``Ply``) when the
            caller has read them already (``score_to_dir``); else read from the paths.
    Returns:
        The ``slicer`` folder.
    """
    from colonmatch.io.cloud import read_cloud, validate_cloud
    from colonmatch.io.ply import read_ply, write_ply
    from colonmatch.scoring.answers import summarise_table
    from colonmatch.scoring.vertex_sigma import patch_interpolation

    out = Path(folder) / EXPORT_DIR
    out.mkdir()
    mesh_path = Path(ctc_dir) / "colon.ply"
    if colon is None and mesh_path.is_file():
        colon = read_ply(mesh_path)
    if colon is not None:
        interp = patch_interpolation(colon.points, table.centers_mm)
        write_vtp(out / "colon_sigma.vtp", colon.points, colon.faces,
                  {sigma_array_name(m.name): interp(m.sigma) for m in table.methods},
                  normals=colon.normals)
    pcd = read_cloud(cloud_path) if cloud is None else cloud
    colors = (np.round(np.asarray(pcd.colors) * 255).astype(np.uint8)
              if pcd.has_colors() else None)
    normals = np.asarray(pcd.normals) if pcd.has_normals() else None
    points, normals = validate_cloud(np.asarray(pcd.points), normals, source=str(cloud_path))
    # The cloud as scored, in its own frame: what transform_{method}.tfm moves in Slicer.
    write_vtp(out / "oc_cloud.vtp", points, None, {}, normals=normals, colors=colors)
    summary = summarise_table(table)
    for m in table.methods:
        write_candidates(out / f"candidates_{m.name}.mrk.json", table, m.name, top_k=top_k)
        if m.T_ct_oc is None:
            continue
        patch = summary[m.name].verdict.patch_id
        T = np.asarray(m.T_ct_oc[patch], float)
        points_ct, normals_ct = register_cloud(T, points, normals)
        write_ply(out / f"oc_cloud_{m.name}.ply", points_ct, normals_ct, colors=colors,
                         comments=(f"SPACE={SPACE}", f"colonmatch: OC cloud in {FRAME}, "
                                   f"method {m.name}, patch {patch}"))
        write_vtp(out / f"oc_cloud_{m.name}.vtp", points_ct, None, {}, normals=normals_ct,
                  colors=colors)
        write_transform(out / f"transform_{m.name}", T, method=m.name, patch_id=patch,
                        sigma_mm=float(m.sigma[patch]), label=str(table.labels[patch]),
                        polyp_id=int(table.polyp_ids[patch]))
    return out


def sigma_array_name(method: str) -> str:
    """The point-data array of ``method``'s σ in ``colon_sigma.vtp``."""
    return f"sigma_{method}_mm"


def register_cloud(T_ct_oc: np.ndarray, points_oc: np.ndarray,
                   normals_oc: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) points (and unit normals) of the OC cloud carried into CT space by ``T_ct_oc``
    (a similarity: its scale moves points, not normal directions)."""
    from colonmatch.transforms import apply_T

    points_ct = apply_T(T_ct_oc, np.asarray(points_oc, float))
    if normals_oc is None:
        return points_ct, None
    n = np.asarray(normals_oc, float) @ T_ct_oc[:3, :3].T
    return points_ct, n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


# ----- the transform: ITK .tfm and JSON -----

def write_transform(stem: Path, T_ct_oc: np.ndarray, *, method: str, patch_id: int,
                    sigma_mm: float, label: str, polyp_id: int) -> None:
    """``stem.tfm`` (ITK, written by SimpleITK) and ``stem.json`` for one fitted ``T_ct_oc``.

    The .tfm holds ``T_oc_ct = T_ct_oc⁻¹``: an ITK transform maps points of the fixed space
    (here the CT) to the moving space (the OC cloud), the direction a resampler needs. Slicer
    inverts a linear transform file on loading (resampling → modelling), so its "to parent"
    is ``T_ct_oc``: the OC cloud placed under it lands on the CT.
    """
    T = np.asarray(T_ct_oc, float)
    tfm = stem.parent / f"{stem.name}.tfm"
    write_itk_transform(tfm, np.linalg.inv(T))
    record = {
        "T_ct_oc": (T + 0.0).tolist(),      # + 0.0: no "-0.0" in the file
        "scale": float(similarity_scale(T)), "method": method,
        "patch_id": int(patch_id), "label": label,
        "polyp_id": None if polyp_id < 0 else int(polyp_id), "sigma_mm": sigma_mm,
        "frame": FRAME, "from": "OC cloud frame (reconstruction units)",
        "tfm": {"file": tfm.name, "holds": "T_oc_ct = inverse(T_ct_oc)",
                "direction": "ITK resampling: fixed CT (LPS mm) to moving OC cloud"},
    }
    (stem.parent / f"{stem.name}.json").write_text(json.dumps(record, indent=2) + "\n",
                                                  encoding="utf-8")


def write_itk_transform(path: Path, T: np.ndarray) -> None:
    """A 4×4 similarity (or affine) ``T`` as an ITK transform file, centre at the origin:
    ``Similarity3DTransform`` when its linear part is a scaled rotation, else
    ``AffineTransform`` (exact either way, to rounding)."""
    import SimpleITK as sitk

    A, t = np.asarray(T, float)[:3, :3], np.asarray(T, float)[:3, 3]
    tx = sitk.Similarity3DTransform()
    try:
        tx.SetMatrix(A.ravel().tolist())
    except RuntimeError:     # not a scaled rotation (a reflection, a shear): keep it whole
        tx = sitk.AffineTransform(A.ravel().tolist(), t.tolist())
    else:
        tx.SetTranslation(t.tolist())
    sitk.WriteTransform(tx, str(path))


# ----- the ranked candidates: Slicer markups -----

def write_candidates(path: Path, table: ScoreTable, method: str, *, top_k: int = TOP_K) -> None:
    """The ``top_k`` lowest-σ patch centres of ``method`` as a Slicer markups point list,
    labelled ``"1: polyp 2 (σ 0.83 mm)"``, ``"2: fold, patch 208 (σ 1.31 mm)"``."""
    from colonmatch.io.markups import write_markups

    m = table[method]
    order = m.top(top_k)
    labels, descriptions = [], []
    for rank, i in enumerate(order, 1):
        pid = int(table.polyp_ids[i])
        what = f"polyp {pid}" if pid >= 0 else f"{table.labels[i]}, patch {int(i)}"
        labels.append(f"{rank}: {what} (σ {m.sigma[i]:.3g} mm)")
        descriptions.append(f"{method}: patch {int(i)} ({table.labels[i]}), σ "
                            f"{float(m.sigma[i]):.4f} mm, {float(m.sigma_over_min[i]):.3f} × "
                            f"the lowest, rank {rank} of {len(m.sigma)}")
    write_markups(path, labels, np.asarray(table.centers_mm, float)[order],
                  descriptions=descriptions, name=f"colonmatch {method} candidates")


# ----- writers: VTK XML PolyData and binary PLY -----

def write_vtp(path: Path, points: np.ndarray, faces: np.ndarray | None,
              point_data: Mapping[str, np.ndarray], *, normals: np.ndarray | None = None,
              colors: np.ndarray | None = None, space: str = SPACE) -> None:
    """A triangle mesh, or a point cloud, as VTK XML PolyData (raw appended binary,
    little-endian, UInt64 block headers) with the field-data string ``SPACE`` Slicer reads.

    Args:
        points: (V, 3) vertices.
        faces: (F, 3) vertex indices (Polys); None: a cloud, one vertex cell per point (Verts:
            VTK, Slicer and ParaView draw cells, not bare points).
        point_data: name → (V,) Float64 arrays; the first is the active scalars.
        normals: (V, 3) vertex normals or None.
        colors: (V, 3) uint8 colours (array ``RGB``; the active scalars when ``point_data`` is
            empty) or None.
    """
    points = np.ascontiguousarray(points, "<f8").reshape(-1, 3)
    V = len(points)
    if faces is None:
        cells, conn, offs = "Verts", np.arange(V, dtype="<i8"), np.arange(1, V + 1, dtype="<i8")
    else:
        conn = np.asarray(faces, "<i8").reshape(-1, 3)
        if len(conn) and (conn.min() < 0 or conn.max() >= V):
            raise ValueError("face indices outside the vertex list")
        cells, conn, offs = "Polys", conn.ravel(), 3 * np.arange(1, len(conn) + 1, dtype="<i8")
    blocks: list[bytes] = []

    def appended(data: np.ndarray, vtk_type: str, name: str, ncomp: int = 1) -> str:
        offset = sum(len(b) for b in blocks)
        raw = data.tobytes()
        blocks.append(np.uint64(len(raw)).astype("<u8").tobytes() + raw)
        comps = f' NumberOfComponents="{ncomp}"' if ncomp > 1 else ""
        return (f'<DataArray type="{vtk_type}" Name={_q(name)}{comps} format="appended" '
                f'offset="{offset}"/>')

    names = list(point_data)
    scalars = names[0] if names else "RGB" if colors is not None else None
    pd_attrs = (f" Scalars={_q(scalars)}" if scalars else "") + (
        ' Normals="Normals"' if normals is not None else "")
    pd = [appended(np.ascontiguousarray(point_data[n], "<f8").reshape(V), "Float64", n)
          for n in names]
    if normals is not None:
        pd.append(appended(np.ascontiguousarray(normals, "<f4").reshape(V, 3), "Float32",
                           "Normals", 3))
    if colors is not None:
        pd.append(appended(np.ascontiguousarray(colors, "u1").reshape(V, 3), "UInt8", "RGB", 3))
    pts = appended(points, "Float64", "Points", 3)
    cell_arrays = [appended(conn, "Int64", "connectivity"), appended(offs, "Int64", "offsets")]
    counts = {k: len(offs) if k == cells else 0 for k in ("Verts", "Lines", "Strips", "Polys")}
    chars = " ".join(str(b) for b in space.encode("ascii")) + " 0"
    head = "\n".join([
        '<?xml version="1.0"?>',
        '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" '
        'header_type="UInt64">',
        "  <PolyData>",
        "    <FieldData>",
        f'      <Array type="String" Name="SPACE" NumberOfTuples="1" format="ascii">{chars}'
        "</Array>",
        "    </FieldData>",
        f'    <Piece NumberOfPoints="{V}" '
        + " ".join(f'NumberOf{k}="{n}"' for k, n in counts.items()) + ">",
        f"      <PointData{pd_attrs}>",
        *(f"        {a}" for a in pd),
        "      </PointData>",
        "      <Points>",
        f"        {pts}",
        "      </Points>",
        f"      <{cells}>",
        *(f"        {a}" for a in cell_arrays),
        f"      </{cells}>",
        "    </Piece>",
        "  </PolyData>",
        '  <AppendedData encoding="raw">',
        "   _"])
    with open(path, "wb") as f:
        f.write(head.encode("utf-8"))
        for b in blocks:
            f.write(b)
        f.write(b"\n  </AppendedData>\n</VTKFile>\n")


def _q(text: str) -> str:
    return f'"{html.escape(text, quote=True)}"'
