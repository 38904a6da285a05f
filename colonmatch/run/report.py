"""The run's report: the paper's Table 1 and Figs. 5-6 for every method, timings, viewer command.

Markdown for reading in a repository, HTML for a browser, PNG figures with matplotlib.
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np


def _fig6(table, m, polyp_patches, correct_patch, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sig = m.sigma
    fig, ax = plt.subplots(figsize=(10, 3.2))
    ax.plot(np.arange(len(sig)), sig, "-", color="0.6", lw=0.8)
    ax.plot(np.arange(len(sig)), sig, ".", color="0.35", ms=3, label="surface structures (patches)")
    pp = np.array(sorted(polyp_patches.values()), int)
    if len(pp):
        ax.plot(pp, sig[pp], "o", color="tab:blue", ms=7, label="CTC polyp candidates")
    if correct_patch is not None:
        ax.plot([correct_patch], [sig[correct_patch]], "o", color="tab:red", ms=9, label="correct polyp")
    ax.set_xlabel("patch")
    ax.set_ylabel("σ (mm)")
    ax.set_yscale("log")
    ax.set_title(f"{m.name}: σ over all {len(sig)} surface structures (cf. the paper's Fig. 6)")
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _fig5(cloud_pts: np.ndarray, T_world_cam: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = cloud_pts[:: max(1, len(cloud_pts) // 6000)]
    eyes = T_world_cam[:, :3, 3]
    look = T_world_cam[:, :3, 2]
    scale = 0.08 * np.ptp(pts, axis=0).max()
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    for ax, (a, b) in zip(axes, ((0, 1), (0, 2), (1, 2)), strict=True):
        ax.scatter(pts[:, a], pts[:, b], s=0.5, c=pts[:, 3 - a - b], cmap="copper")
        ax.plot(eyes[:, a], eyes[:, b], ".", color="m", ms=4)
        for e, d in zip(eyes[::3], look[::3], strict=True):
            ax.plot([e[a], e[a] + scale * d[a]], [e[b], e[b] + scale * d[b]], "-", color="tab:green", lw=0.8)
        ax.set_aspect("equal")
        ax.set_xlabel("xyz"[a])
        ax.set_ylabel("xyz"[b])
    fig.suptitle("OC reconstruction with the camera positions (magenta) and viewing directions "
                 "(green), cf. the paper's Fig. 5")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def case_preset(truth_json: str | Path | None) -> str | None:
    """The phantom preset (``"paper"``, ``"random"``) of a case's truth.json; None without
    one (a patient's case, or a phantom written before presets were recorded)."""
    import json

    if truth_json is None or not Path(truth_json).is_file():
        return None
    try:
        preset = json.loads(Path(truth_json).read_text(encoding="utf-8")).get("preset")
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        return None
    return preset if isinstance(preset, str) else None


def write_report(out: Path, *, table, figures, cloud_world: np.ndarray, T_world_cam: np.ndarray,
                 timings: dict, view_dir: str, case_name: str,
                 diameters: dict[int, float], preset: str | None = None) -> Path:
    """Write report.md, report.html and figures/ into ``out``; returns the Markdown path.

    With ground truth (the target polyp of ``figures`` is known) the answer table holds the
    paper's yardsticks (the correct polyp's rank and σ, the wrong polyp's ratio); without it,
    the answer, its confidence, the margin to the rival answer and what that rival is.

    Args:
        table: the :class:`ScoreTable`; figures: its :func:`paper_figures`.
        cloud_world: (N, 3) the fused OC cloud; T_world_cam: (F, 4, 4) the sweep's poses.
        view_dir: the result folder for the viewer's command line, and case_name the case
            folder, both as :func:`colonmatch.io.paths.recorded_path` names them from the
            result folder (``.`` and ``../case``, unless absolute paths were asked for).
        diameters: polyp id → diameter in mm, where reported.
        preset: the phantom preset of the case (:func:`case_preset`); the paper's own
            figures are quoted only for a ``paper`` phantom, the experiment they describe.
    """
    from colonmatch.scoring.answers import summarise_table

    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    ids = np.asarray(table.polyp_ids)
    polyp_patches = {int(ids[i]): int(i) for i in np.flatnonzero(ids >= 0)}
    diam = diameters
    for m, f in zip(table.methods, figures, strict=True):
        _fig6(table, m, polyp_patches, f.correct_patch, figs / f"fig6_sigma_{m.name}.png")
    _fig5(cloud_world, T_world_cam, figs / "fig5_reconstruction.png")

    def name(pid):
        return f"{diam[pid]:g} mm polyp (id {pid})" if pid in diam else f"polyp {pid}"

    def patch(i):
        pid = int(ids[i])
        return f"patch {i}, {name(pid) if pid >= 0 else table.labels[i]}"

    lines = ["# colonmatch report", "", f"Case: `{case_name}`", ""]
    summary = summarise_table(table)
    truth = any(f.correct_patch is not None for f in figures)
    lines += ["## Which CTC structure is the OC view?", ""]
    if truth:
        lines += ["| method | answer | confidence | best patch | label | correct polyp's rank | "
                  "σ at correct (mm) | σ at nearest wrong polyp / σ at correct | time (s) |",
                  "|---|---|---|---|---|---|---|---|---|"]
    else:
        lines += ["| method | answer | confidence | best patch | σ best (mm) | runner-up | "
                  "σ runner-up / σ best | time (s) |",
                  "|---|---|---|---|---|---|---|---|"]
    for m, f in zip(table.methods, figures, strict=True):
        v = summary[m.name].verdict
        answer = "no reported polyp in view" if v.polyp_id is None else name(v.polyp_id)
        conf = "not calibrated" if v.confidence is None else f"{v.confidence:.2f}"
        if truth:
            ratio = ("no other polyp" if f.ratio_other_polyp is None
                     else f"{f.ratio_other_polyp:.2f}")
            lines.append(f"| {m.name} | {answer} | {conf} | {f.best_patch} | {f.best_label} | "
                         f"{f.correct_rank} | {f.sigma_correct_mm:.3g} | {ratio} | "
                         f"{m.time_s:.1f} |")
            continue
        # The rival answer's best patch; with no other answer possible (no polyp reported),
        # the second-best patch of all.
        rival = v.rival_patch_id if v.rival_patch_id is not None else \
            summary[m.name].best_patch.runner_up_patch_id
        runner = ("only one patch", "no margin") if rival is None else (
            patch(rival), f"{m.sigma[rival] / m.sigma[v.patch_id]:.2f}")
        lines.append(f"| {m.name} | {answer} | {conf} | {patch(v.patch_id)} | "
                     f"{m.sigma[v.patch_id]:.3g} | {runner[0]} | {runner[1]} | "
                     f"{m.time_s:.1f} |")
    lines += ["", "The answer is the reported polyp whose patch fits best of all patches, or "
              "\"no reported polyp in view\" when a fold or wall patch fits better than every "
              "polyp; its confidence is calibrated on the benchmark suite (docs/formats.md)."]
    if not truth:
        lines += ["", "No ground truth for this case: the runner-up is the best patch that "
                  "would give another answer (the best polyp patch when the answer is \"no "
                  "reported polyp\", else the best patch of anything else), and σ runner-up / "
                  "σ best is the margin the answer holds over it."]
    pids = sorted(polyp_patches)
    if pids:
        lines += ["", "## Table 1 of the paper: σ at each CTC polyp for the OC reconstruction",
                  ""]
        norm = pids if truth else []       # σ / σ at the correct polyp needs the truth
        lines += [_row(["method", *(f"σ {name(p)}" for p in pids),
                        *(f"normalised {name(p)}" for p in norm)]),
                  "|---|" + "---|" * (len(pids) + len(norm))]
        lines += [_row([f.method, *(f"{f.polyp_sigma_mm[p]:.3g}" for p in pids),
                        *(f"{f.polyp_ratio[p]:.2f}" for p in norm)]) for f in figures]
    else:
        lines += ["", "No polyp is reported in the CTC annotations: the answer is where on the "
                  "colon the OC view lies, not which polyp it shows."]
    if preset == "paper":
        lines += ["", "The paper (rigid CPD, printed phantom): σ at the wrong polyp is 3.9 × σ "
                  "at the correct one, and the correct polyp is the global minimum over 370 "
                  "structures."]
    lines += [""]
    lines += ["## Top 5 patches per method", ""]
    for m in table.methods:
        order = m.top(5)
        lines.append(f"- **{m.name}**: " + ", ".join(
            f"{i} ({table.labels[i]}{' ' + str(table.polyp_ids[i]) if table.polyp_ids[i] >= 0 else ''}, "
            f"σ {m.sigma[i]:.3g})" for i in order))
    lines += ["", "## Figures", "", "![reconstruction](figures/fig5_reconstruction.png)", ""]
    lines += [f"![sigma {m.name}](figures/fig6_sigma_{m.name}.png)" for m in table.methods]
    lines += ["", "## Timings", "", "| stage | seconds |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in timings.items()]
    lines += ["", "## Review in the browser", ""]
    if not Path(view_dir).is_absolute():
        lines += ["In the folder of this report:", ""]
    lines += [f"    colonmatch view {view_dir}", ""]
    md = out / "report.md"
    md.write_text("\n".join(lines) + "\n", encoding="utf-8")
    (out / "report.html").write_text(_to_html(lines), encoding="utf-8")
    return md


def _row(cells) -> str:
    return "| " + " | ".join(cells) + " |"


def _to_html(lines: list[str]) -> str:
    """A small Markdown subset (headings, tables, images, lists, code) to HTML."""
    out, in_table = [], False
    for ln in lines:
        if ln.startswith("|"):
            cells = [c.strip() for c in ln.strip("|").split("|")]
            if set("".join(cells)) <= set("-"):
                continue
            tag = "th" if not in_table else "td"
            if not in_table:
                out.append("<table>")
                in_table = True
            out.append("<tr>" + "".join(f"<{tag}>{html.escape(c)}</{tag}>" for c in cells) + "</tr>")
            continue
        if in_table:
            out.append("</table>")
            in_table = False
        if ln.startswith("#"):
            level = len(ln) - len(ln.lstrip("#"))
            out.append(f"<h{level}>{html.escape(ln.lstrip('#').strip())}</h{level}>")
        elif ln.startswith("!["):
            src = ln[ln.index("(") + 1:-1]
            out.append(f'<p><img src="{html.escape(src)}" style="max-width:100%"></p>')
        elif ln.startswith("- "):
            out.append(f"<li>{html.escape(ln[2:]).replace('**', '')}</li>")
        elif ln.startswith("    "):
            out.append(f"<pre>{html.escape(ln.strip())}</pre>")
        elif ln:
            out.append(f"<p>{html.escape(ln)}</p>")
    if in_table:
        out.append("</table>")
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse}"
             "td,th{border:1px solid #bbb;padding:3px 8px}")
    return f"<!doctype html><html><head><meta charset='utf-8'><title>colonmatch report</title><style>{style}</style></head><body>" + "\n".join(out) + "</body></html>\n"
