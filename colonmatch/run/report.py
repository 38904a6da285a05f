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


def write_report(out: Path, *, table, figures, cloud_world: np.ndarray, T_world_cam: np.ndarray,
                 timings: dict, view_dir: str, case_name: str,
                 diameters: dict[int, float]) -> Path:
    """Write report.md, report.html and figures/ into ``out``; returns the Markdown path.

    Args:
        table: the :class:`ScoreTable`; figures: its :func:`paper_figures`.
        cloud_world: (N, 3) the fused OC cloud; T_world_cam: (F, 4, 4) the sweep's poses.
        view_dir: the result folder for the viewer's command line, and case_name the case
            folder, both as :func:`colonmatch.io.paths.recorded_path` names them from the
            result folder (``.`` and ``../case``, unless absolute paths were asked for).
        diameters: polyp id → diameter in mm, where reported.
    """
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

    lines = ["# colonmatch report", "", f"Case: `{case_name}`", ""]
    summary = table.summary()
    lines += ["## Which CTC structure is the OC view?", "",
              "| method | answer | best patch | label | correct polyp's rank | σ at correct (mm) | "
              "σ at nearest wrong polyp / σ at correct | time (s) |",
              "|---|---|---|---|---|---|---|---|"]
    for m, f in zip(table.methods, figures, strict=True):
        lines.append(f"| {m.name} | {summary[m.name].verdict.text} | {f.best_patch} | "
                     f"{f.best_label} | {_fmt(f.correct_rank, 0)} | {_fmt(f.sigma_correct_mm)} | "
                     f"{_fmt(f.ratio_other_polyp, 2)} | {m.time_s:.1f} |")
    lines += ["", "The answer is the reported polyp whose patch fits best of all patches, or "
              "\"no reported polyp in view\" when a fold or wall patch fits better than every "
              "polyp; its confidence is calibrated on the benchmark suite (docs/formats.md)."]
    lines += ["", "## Table 1 of the paper: σ at each CTC polyp for the OC reconstruction", ""]
    pids = sorted(polyp_patches)
    lines += ["| method | " + " | ".join(f"σ {name(p)}" for p in pids) + " | "
              + " | ".join(f"normalised {name(p)}" for p in pids) + " |",
              "|---|" + "---|" * (2 * len(pids))]
    for f in figures:
        lines.append(f"| {f.method} | " + " | ".join(_fmt(f.polyp_sigma_mm[p]) for p in pids) + " | "
                     + " | ".join(_fmt(f.polyp_ratio[p], 2) for p in pids) + " |")
    lines += ["", "The paper (rigid CPD, printed phantom): σ at the wrong polyp is 3.9 × σ at the "
              "correct one, and the correct polyp is the global minimum over 370 structures.", ""]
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
    md.write_text("\n".join(lines) + "\n")
    (out / "report.html").write_text(_to_html(lines))
    return md


def _fmt(v, nd: int = 3) -> str:
    return "–" if v is None else f"{v:.{nd}g}" if nd == 3 else f"{v:.{nd}f}"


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
