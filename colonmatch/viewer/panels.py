"""What the viewer's panels show, as plain functions of the result: markdown and a plotly figure."""

from __future__ import annotations

import html
import re

import numpy as np

from colonmatch.viewer.data import MethodScores, ResultData

# Text a result's files (or a colleague) wrote reaches the page only through plain_markdown.
MAX_SHOWN_CHARS = 2000
# C0/C1 controls and the bidirectional overrides and isolates, which would let a name read as
# another (U+202E turns "gpj.exe" around); line breaks would end a table row or a paragraph.
_UNSHOWN = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u061c\u200e\u200f\u202a-\u202e\u2066-\u2069]")
_BREAKS = re.compile(r"[\t\n\r\u2028\u2029]+")
# Markdown's syntax characters; "/" and "." too, so that no URL or www. becomes a GFM autolink.
_SYNTAX = re.compile(r"([\\`*_{}\[\]()#+\-.!|~/@$^=\"'])")


def plain_markdown(text, *, max_chars: int = MAX_SHOWN_CHARS) -> str:
    """``text`` as markdown that shows it verbatim, on one line: raw HTML, markdown syntax (links,
    images, emphasis, tables) and autolinks escaped, line breaks as spaces, control and
    bidirectional-override characters as U+FFFD, cut to ``max_chars``. Every text from a file
    (names, labels, notes, reviews, batch tables) goes through it: viser renders raw HTML and
    images inside markdown, and result folders are shared between colleagues."""
    return html.escape(_SYNTAX.sub(r"\\\1", one_line(text, max_chars)), quote=False)


def plain_text(text, *, max_chars: int = MAX_SHOWN_CHARS) -> str:
    """``text`` for a plotly title or hover text, which render a few HTML tags and entities:
    as :func:`plain_markdown`, with only HTML escaped."""
    return html.escape(one_line(text, max_chars), quote=False)


def one_line(text, max_chars: int = MAX_SHOWN_CHARS) -> str:
    """``text`` on one line, control and bidirectional-override characters as U+FFFD, cut to
    ``max_chars``: for a terminal too, where an escape sequence from a file could rewrite the
    screen or the clipboard."""
    text = str(text)
    if len(text) > max_chars:
        text = f"{text[:max_chars]}… ({len(text) - max_chars} more characters)"
    return _UNSHOWN.sub("\ufffd", _BREAKS.sub(" ", text))


def ranked_label(d: ResultData, m: MethodScores, k: int) -> str:
    """One row of the ranked list."""
    tag = f" · polyp {d.polyp_ids[k]}" if d.polyp_ids[k] >= 0 else f" · {d.labels[k]}"
    return f"#{m.rank[k]}  patch {k}  σ {m.sigma[k]:.3g} mm{tag}"


def selection_markdown(d: ResultData, m: MethodScores, k: int) -> str:
    """The inspected patch: label, σ, rank, σ/σ_min, centre."""
    polyp = f", polyp {d.polyp_ids[k]}" if d.polyp_ids[k] >= 0 else ""
    true = " (true match)" if d.polyp_ids[k] >= 0 and d.polyp_ids[k] == d.target_polyp_id else ""
    c = d.centers_mm[k]
    return (f"**patch {k}** · {plain_markdown(d.labels[k])}{polyp}{true}  \n"
            f"σ = **{m.sigma[k]:.4g} mm** · rank **{m.rank[k]}** / {len(m.sigma)} · "
            f"σ/σ_min = **{m.sigma_over_min[k]:.3g}**  \n"
            f"centre ({c[0]:.1f}, {c[1]:.1f}, {c[2]:.1f}) mm · method {plain_markdown(m.name)}")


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
    fig.update_layout(margin=dict(l=40, r=10, t=30, b=40), title=f"σ per patch ({plain_text(m.name)})",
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
    answer = f"**Answer: {plain_markdown(v.text)}**" if v is not None else "**Answer:** –"
    lines = [answer, "", f"{plain_markdown(m.name)}; correct match = {note}", "",
             "| polyp | Ø mm | σ (mm) | σ / σ correct | rank |", "|---|---|---|---|---|"]
    for i in polyp:
        pid = int(d.polyp_ids[i])
        ok = " ✓" if i == correct else ""
        ratio = "–" if correct is None else f"{m.sigma[i] / m.sigma[correct]:.3g}"
        dia = d.polyp_diameters.get(pid)
        dia = "–" if dia is None else f"{float(dia)}"      # read_annotations gives a float
        lines.append(f"| {pid}{ok} | {dia} | {m.sigma[i]:.4g} | "
                     f"{ratio} | {m.rank[i]} |")
    lines += ["", "| method | best wrong / correct | correct rank |", "|---|---|---|"]
    for mm in d.methods:
        c = d.correct_patch(mm)
        wrong = [i for i in polyp if i != c]
        ratio = f"{np.nanmin(mm.sigma[wrong]) / mm.sigma[c]:.3g}" if wrong and c is not None else "–"
        lines.append(f"| {plain_markdown(mm.name)} | {ratio} | {'–' if c is None else mm.rank[c]} |")
    return "\n".join(lines)
