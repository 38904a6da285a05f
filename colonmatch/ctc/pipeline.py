"""`extract_ctc`: from a CT volume to the CTC folder (colon.ply, patches, preview, ctc.json)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from colonmatch.ctc.annotations import Annotations, check_in_volume, read_annotations
from colonmatch.ctc.labels import label_patches
from colonmatch.ctc.mesh import ColonMesh
from colonmatch.ctc.patches import farthest_point_centres, geodesic_patches
from colonmatch.ctc.preview import write_preview
from colonmatch.ctc.record import (
    BUILT_IN,
    CTCRecord,
    CTGrid,
    LumenRecord,
    MeshRecord,
    PatchCounts,
    PolypPatch,
    write_ctc_record,
)
from colonmatch.ctc.sampling import poisson_disk_samples
from colonmatch.ctc.segment import lumen_from_mask, segment_lumen
from colonmatch.ctc.settings import CTCSettings
from colonmatch.ctc.store import PatchSet, settings_json, write_patches
from colonmatch.ctc.surface import decimate, extract_surface
from colonmatch.errors import InputError
from colonmatch.io.atomic import atomic_dir
from colonmatch.io.ct import CTVolume, check_ct, mask_from_labels, read_ct, read_mask
from colonmatch.io.ply import write_mesh

# Triangle area (mm^2) of the coarse mesh that carries geodesic distances: edges of about
# 2 mm, fine enough for a patch's rim, 5-10x fewer vertices for Dijkstra than the wall mesh.
GEODESIC_MM2 = 2.0
# An annotated polyp farther than this from the wall (beyond its own diameter) is not on this
# colon: wrong frame (RAS instead of LPS?) or wrong case.
POLYP_OFF_WALL_MM = 5.0
# The steps the progress bar counts, in order (the keys of timings_s).
STEPS = ("read", "segment", "surface", "patches", "write")


@dataclasses.dataclass(frozen=True)
class CTCResult:
    """What `extract_ctc` wrote and measured."""

    out_dir: Path
    patches: PatchSet
    lumen_volume_ml: float
    n_triangles: int
    area_mm2: float
    polyps: tuple[PolypPatch, ...]
    timings_s: dict


def extract_ctc(ct: str | Path | CTVolume, out_dir: str | Path, *, settings: CTCSettings = CTCSettings(),
                annotations: str | Path | Annotations | None = None, seed_point_mm=None,
                overwrite: bool = False, series: str | None = None,
                lumen_mask: str | Path | np.ndarray | None = None, lumen_label: int | None = None,
                progress: bool = True) -> CTCResult:
    """Segment the colon of ``ct``, mesh its wall and cut ``settings.n_patches`` patches.

    Args:
        ct: a DICOM series folder, a .nii/.nii.gz/.mha/.mhd/.nrrd file, or a CTVolume.
        out_dir: the CTC folder to write; it appears only when everything succeeded.
        annotations: polyps (CSV, Slicer .mrk.json or truth.json path, or Annotations) in CT
            physical mm.
        seed_point_mm: (3,) a point in the colon's air, when it is not the largest gas volume.
        series: which series of a DICOM folder holding several (``colonmatch.io.dicom.choose_series``).
        lumen_mask: the colon instead of the built-in air segmentation: a label image on the
            CT's grid (any CT file type) or a (Z, Y, X) bool or label array; its one non-zero
            label is colon, or ``== lumen_label`` (``colonmatch.io.ct.mask_from_labels``). The wall is still the half-way HU level around its air
            (``colonmatch.ctc.segment.lumen_from_mask``).
        progress: a progress bar over the steps on stderr when it is a terminal (how, not
            what: not recorded).

    Raises:
        InputError: bad input, naming the file and the problem; nothing is written then.
    """
    import numbers

    from tqdm import tqdm

    if lumen_mask is not None and seed_point_mm is not None:
        raise InputError("--seed-point", "a lumen mask says where the colon is: give --seed-point "
                         "or --lumen-mask, not both")
    if lumen_label is not None and (lumen_mask is None or isinstance(lumen_label, bool)
                                    or not isinstance(lumen_label, numbers.Integral)):
        raise InputError("--lumen-label", f"must be a whole number and needs --lumen-mask (the label "
                         f"image it picks from), got {lumen_label!r}")
    if lumen_label is not None and lumen_label < 1:
        raise InputError("--lumen-label", f"must be a label of the colon, 1 or more, got {lumen_label} "
                         "(0 is the background)")
    if series is not None and not isinstance(ct, (str, Path)):
        raise InputError("--series", "picks a DICOM folder's series; the CT was given as a volume")
    source = str(ct) if isinstance(ct, (str, Path)) else "CT volume"
    mask_name = (BUILT_IN if lumen_mask is None else Path(lumen_mask).name
                 if isinstance(lumen_mask, (str, Path)) else "array")
    inputs = (ct, annotations, lumen_mask)      # as given: atomic_dir checks the paths among them
    if isinstance(annotations, (str, Path)):
        annotations = read_annotations(annotations)
    timings: dict[str, float] = {}
    clock = time.perf_counter()
    # On a terminal only (tqdm's disable=None): a bar in a log or a pipe would leave its frames
    # above the one line a bad input ends with. leave=False clears it on a terminal.
    with tqdm(total=len(STEPS), desc="ctc", unit="step", disable=None if progress else True,
              leave=False, mininterval=0, miniters=1) as bar, \
            atomic_dir(out_dir, overwrite=overwrite, inputs=inputs, command="ctc") as tmp:

        def lap(name: str) -> None:
            nonlocal clock
            now = time.perf_counter()
            timings[name] = round(now - clock, 3)
            clock = now
            bar.update()
            if len(timings) < len(STEPS):
                bar.set_postfix_str(STEPS[len(timings)])

        bar.set_postfix_str(STEPS[0])
        volume = read_ct(ct, series=series) if isinstance(ct, (str, Path)) else check_ct(ct)
        if annotations is not None:
            check_in_volume(annotations, volume)
        if isinstance(lumen_mask, (str, Path)):
            mask_source = str(lumen_mask)
            lumen_mask = read_mask(lumen_mask, volume, label=lumen_label)
        elif lumen_mask is not None:
            mask_source = "lumen mask"
            lumen_mask = mask_from_labels(lumen_mask, label=lumen_label, source=mask_source)
        lap("read")
        # Step 1: the lumen, apart from outside air and other gas (or the user's mask's air).
        if lumen_mask is None:
            lumen = segment_lumen(volume, settings=settings, seed_point_mm=seed_point_mm, source=source)
        else:
            lumen = lumen_from_mask(volume, lumen_mask, settings=settings, source=mask_source)
            del lumen_mask
        lap("segment")
        # Step 2: its wall as a mesh in physical mm, normals into the lumen.
        surface = extract_surface(volume, lumen, settings=settings)
        mesh = surface.mesh
        V, F = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
        lap("surface")
        # Step 3: even samples on the wall; centres at the polyps, then farthest-point.
        samples = poisson_disk_samples(V, F, np.asarray(mesh.vertex_normals),
                                       spacing_mm=settings.point_spacing_mm,
                                       rng=np.random.default_rng(settings.seed))
        polyp_ids, polyp_centres, polyp_anchors, wall_dist = _polyp_anchors(mesh, annotations)
        if settings.n_patches > len(samples.points_mm) + len(polyp_ids):
            raise InputError(source, f"the colon wall ({surface.area_mm2:.0f} mm^2) is too small for "
                             f"{settings.n_patches} patches")
        if len(polyp_ids) > settings.n_patches:
            raise InputError("--patches", f"{settings.n_patches} patches cannot hold the "
                             f"{len(polyp_ids)} annotated polyps")
        picked = farthest_point_centres(samples.points_mm, polyp_anchors, settings.n_patches)
        anchors = np.concatenate([polyp_anchors, samples.points_mm[picked]])
        # Step 4: geodesic patches and their labels.
        # Distances along the wall need no more detail than a triangle per GEODESIC_MM2.
        V_g, F_g = decimate(V, F, max(int(surface.area_mm2 / GEODESIC_MM2), 1000))
        cut = geodesic_patches(V_g, F_g, samples, anchors, settings.patch_radius_mm)
        ids = np.concatenate([polyp_ids, np.full(len(picked), -1, np.int64)])
        labels = label_patches(anchors, V, np.asarray(mesh.vertex_normals), ids, annotations, settings=settings)
        points = samples.points_mm[cut.sample_index]
        normals = samples.normals[cut.sample_index]
        mean_n = np.add.reduceat(normals, cut.offsets[:-1], axis=0) if len(normals) else np.zeros((0, 3))
        mean_n /= np.maximum(np.linalg.norm(mean_n, axis=1, keepdims=True), 1e-12)
        # A polyp patch is centred on the annotated point itself, as the report gives it.
        centres = anchors.copy()
        centres[:len(polyp_ids)] = polyp_centres
        patches = PatchSet(centers_mm=centres, normals=mean_n, labels=labels, polyp_ids=ids,
                           offsets=cut.offsets, points_mm=points.astype(np.float32),
                           all_point_normals=normals.astype(np.float32),
                           radius_mm=float(settings.patch_radius_mm),
                           settings_json=settings_json(settings))
        lap("patches")
        polyps = tuple(PolypPatch(int(p), i, tuple(float(v) for v in polyp_centres[i]), float(wall_dist[i]))
                       for i, p in enumerate(polyp_ids))
        _write(tmp, mesh, patches, volume, lumen, surface, polyps, source, settings, timings,
               mask=mask_name, label=lumen_label)
        lap("write")
    return CTCResult(out_dir=Path(out_dir), patches=patches, lumen_volume_ml=lumen.volume_ml,
                     n_triangles=len(F), area_mm2=surface.area_mm2, polyps=polyps, timings_s=timings)


def _polyp_anchors(mesh, annotations: Annotations | None):
    """Polyp ids (K,), annotated centres (K, 3), nearest wall points (K, 3), distances (K,)."""
    if annotations is None or not annotations.polyps:
        z = np.zeros((0, 3))
        return np.zeros(0, np.int64), z, z, np.zeros(0)
    ids = np.array([p.polyp_id for p in annotations.polyps], np.int64)
    centres = np.array([p.center_mm for p in annotations.polyps], float)
    colon = ColonMesh.from_open3d(mesh)
    closest, dist = colon.closest_points(centres)
    for p, d in zip(annotations.polyps, dist, strict=True):
        if d > p.diameter_mm + POLYP_OFF_WALL_MM:
            raise InputError(annotations.source, f"polyp {p.polyp_id} at {np.round(p.center_mm, 1).tolist()} mm "
                             f"is {d:.1f} mm from the colon wall: annotations must be in the CT's physical "
                             "frame (LPS mm), as a DICOM viewer shows it")
    V, N = np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals)
    anchors = np.array([_polyp_top(colon, V, N, c, p.diameter_mm, cl)
                        for c, p, cl in zip(centres, annotations.polyps, closest, strict=True)])
    return ids, centres, anchors, dist


def _polyp_top(colon: ColonMesh, vertices: np.ndarray, vertex_normals: np.ndarray, centre: np.ndarray,
               diameter_mm: float, closest: np.ndarray) -> np.ndarray:
    """The wall point straight above an annotated polyp, along the wall's normal there.

    A report's point is often the centre of the polyp's base, inside the tissue. Its nearest
    wall point then lies on the polyp's flank (a 15 mm sessile polyp 6 mm high: 4.7 mm away,
    2.5 mm off its axis), and a patch grown from there is lopsided and spends that distance
    of its radius getting out. The polyp's top, where the wall's normal through the
    annotation leaves the surface, is what a colonoscopist centres in view. The normal is the
    lumen-facing plane fit of the wall in a ring around the polyp (one to two diameters out).
    """
    d = np.linalg.norm(vertices - centre, axis=1)
    ring = (d > diameter_mm) & (d < 2.0 * diameter_mm)
    if np.count_nonzero(ring) < 10:
        return closest.astype(float)
    P = vertices[ring] - vertices[ring].mean(0)
    n = np.linalg.svd(P, full_matrices=False)[2][2]
    if n @ vertex_normals[ring].sum(0) < 0:
        n = -n
    # Cast from below the base (the annotation may sit on the surface) along the normal.
    start = centre - n * (float(np.linalg.norm(closest - centre)) + 1.0)
    t = float(colon.cast_rays(start[None], n[None])["t_hit"][0])
    if not np.isfinite(t) or t > 2.0 * diameter_mm:
        return closest.astype(float)
    return start + t * n


def _write(tmp: Path, mesh, patches: PatchSet, volume: CTVolume, lumen, surface, polyps, source: str,
           settings: CTCSettings, timings: dict, *, mask: str, label: int | None) -> None:
    write_mesh(tmp / "colon.ply", mesh)
    write_patches(tmp, patches)
    write_preview(tmp / "preview.png", np.asarray(mesh.vertices), patches.centers_mm, patches.labels,
                  title=f"{Path(source).name}: {len(patches)} patches, lumen {lumen.volume_ml:.0f} ml")
    n_points = patches.n_points
    components = {("internal_air_components" if mask == BUILT_IN else "air_components_in_mask"):
                  lumen.n_air_components}
    write_ctc_record(tmp, CTCRecord(
        source=Path(source).name,
        settings=settings,
        ct=CTGrid(shape_xyz=tuple(volume.shape_xyz), spacing_xyz=tuple(volume.spacing_xyz.tolist()),
                  origin_xyz=tuple(volume.origin_xyz.tolist()),
                  direction=tuple(volume.direction.ravel().tolist())),
        # Which lumen: "built-in" (air segmentation) or the mask's file name, never its path.
        lumen=LumenRecord(mask=mask, label=label, volume_ml=lumen.volume_ml, air_hu=lumen.air_hu,
                          wall_hu=lumen.wall_hu, **components),
        mesh=MeshRecord(triangles_marching_cubes=surface.n_triangles_marching_cubes,
                        triangles=len(mesh.triangles), vertices=len(mesh.vertices),
                        area_mm2=surface.area_mm2),
        patches=PatchCounts(count=len(patches), radius_mm=patches.radius_mm,
                            labels={k: int(np.count_nonzero(patches.labels == k))
                                    for k in ("polyp", "fold", "wall")},
                            points_min=int(n_points.min()), points_median=float(np.median(n_points)),
                            points_max=int(n_points.max())),
        polyps=tuple(polyps),
        timings_s=timings))
