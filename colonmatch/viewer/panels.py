"""What the viewer's panels show, as plain functions of the result: markdown and a plotly figure."""

from __future__ import annotations

import html
import re

import numpy as np

from colonmatch.viewer.data import MethodScores, ResultData


def plain_markdown(text: str) -> str:
    """``text`` as markdown that shows it verbatim: HTML and markdown syntax escaped. Notes
    quote what the result's files say, and viser renders raw HTML inside markdown."""
    return re.sub(r"([\\`*_{}\[\]()#+\-.!|~])", r"\\\1", html.escape(text, quote=False))


def ranked_label(d: ResultData, m: MethodScores, k: int) -> str:
    """One row of the ranked list."""
    tag = f" · polyp {d.polyp_ids[k]}" if d.polyp_ids[k] >= 0 else f" · {d.labels[k]}"
    return f"#{m.rank[k]}  patch {k}  σ {m.sigma[k]:.3g} mm{tag}"


def selection_markdown(d: ResultData, m: MethodScores, k: int) -> str:
    """The inspected patch: label, σ, rank, σ/σ_min, centre."""
    polyp = f", polyp {d.polyp_ids[k]}" if d.polyp_ids[k] >= 0 else ""
    true = " (true match)" if d.polyp_ids[k] >= 0 and d.polyp_ids[k] == d.target_polyp_id else ""
    c = d.centers_mm[k]
    return (f"**patch {k}** · {d.labels[k]}{polyp}{true}  \n"
            f"σ = **{m.sigma[k]:.4g} mm** · rank **{m.rank[k]}** / {len(m.sigma)} · "
            f"σ/σ_min = **{m.sigma_over_min[k]:.3g}**  \n"
            f"centre ({c[0]:.1f}, {c[1]:.1f}, {c[2]:.1f}) mm · method `{m.name}`")


def sigma_figure(d: ResultData, m: MethodScores, k: int, *, log: bool = False):
    """σ over all patches, the polyp candidates, the match and the selection (Fig. 6)."""
    import plotly.graph_objects as go

    x = np.arange(len(m.sigma))
    fig = go.Figure()
    fig.add_trace(go.Scatter(x=x, y=m.sigma, mode="markers", name="patches",
                             marker=dict(size=4, color="#888")))
    polyp = np.flatnonzero(d.polyp_ids >= 0)
    if len(polyp):
        fig.add_trace(go.Scatter(x=polyp, y=m.sigma[polyp], mode="markers+text", name="polyp candidates",
                                 text=[f"polyp {d.polyp_ids[i]}" for i in polyp], textposition="top center",
                                 marker=dict(size=10, color="rgb(230,40,40)", symbol="diamond")))
    correct = d.correct_patch(m)
    if correct is not None and d.target_polyp_id is not None:
        fig.add_trace(go.Scatter(x=[correct], y=[m.sigma[correct]], mode="markers", name="true polyp",
                                 marker=dict(size=16, color="rgba(0,0,0,0)",
                                             line=dict(width=2, color="rgb(40,200,80)"))))
    fig.add_trace(go.Scatter(x=[m.best], y=[m.sigma[m.best]], mode="markers", name="match (min σ)",
                             marker=dict(size=14, color="rgb(255,190,0)", symbol="star")))
    fig.add_trace(go.Scatter(x=[k], y=[m.sigma[k]], mode="markers", name="selected",
                             marker=dict(size=12, color="rgba(0,0,0,0)",
                                         line=dict(width=2, color="rgb(0,200,240)"))))
    fig.update_layout(margin=dict(l=40, r=10, t=30, b=40), title=f"σ per patch ({m.name})",
                      xaxis_title="patch", yaxis_title="σ (mm)", yaxis_type="log" if log else "linear",
                      legend=dict(orientation="h", y=-0.25), font=dict(size=10))
    return fig


def polyp_table_markdown(d: ResultData, m: MethodScores) -> str:
    """σ at each annotated polyp, absolute and over σ at the correct match (Table 1)."""
    polyp = np.flatnonzero(d.polyp_ids >= 0)
    if not len(polyp):
        return "_No annotated polyps in the CTC patches._"
    correct = d.correct_patch(m)
    if correct is None:
        note = "unknown (no truth target)"
    else:
        note = "truth.json's target" if d.target_polyp_id is not None else "lowest-σ polyp (no truth.json)"
    v = d.summary[m.name].verdict if m.name in d.summary else None
    answer = f"**Answer: {v.text}**" if v is not None else "**Answer:** –"
    lines = [answer, "", f"`{m.name}`; correct match = {note}", "",
             "| polyp | Ø mm | σ (mm) | σ / σ correct | rank |", "|---|---|---|---|---|"]
    for i in polyp:
        pid = int(d.polyp_ids[i])
        ok = " ✓" if i == correct else ""
        ratio = "–" if correct is None else f"{m.sigma[i] / m.sigma[correct]:.3g}"
        lines.append(f"| {pid}{ok} | {d.polyp_diameters.get(pid, '–')} | {m.sigma[i]:.4g} | "
                     f"{ratio} | {m.rank[i]} |")
    lines += ["", "| method | best wrong / correct | correct rank |", "|---|---|---|"]
    for mm in d.methods:
        c = d.correct_patch(mm)
        wrong = [i for i in polyp if i != c]
        ratio = f"{np.nanmin(mm.sigma[wrong]) / mm.sigma[c]:.3g}" if wrong and c is not None else "–"
        lines.append(f"| {mm.name} | {ratio} | {'–' if c is None else mm.rank[c]} |")
    return "\n".join(lines)
