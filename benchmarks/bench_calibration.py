"""Calibration of the verdict's confidence, and its reliability table, on a batch folder.

    .venv/bin/python benchmarks/bench_calibration.py BATCH_DIR [--cases-in DIR] [--poses track]
        [--methods matcher cpd]

For every finished case of ``BATCH_DIR`` (`colonmatch batch`, or `bench_suite.py`'s
``OUT/batch``; the case folders in ``--cases-in``, default ``BATCH_DIR/../cases_in``) and method: the verdict (:func:`colonmatch.scoring.answers.verdict`), whether it
is right (the target polyp for a polyp view; "no reported polyp in view" for a fold view,
whose truth.json has no target polyp) and x = ln(σ_rival / σ_best). Per method it fits
P(right) = 1 / (1 + exp(-(a x + b + c [abstention]))) by maximum likelihood, prints (a, b, c) for
``answers.CALIBRATION``, and the reliability table: per bin of the stated confidence, how
often the answer was right, with each case's confidence from a fit that left that case out.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

BINS = (0.0, 0.5, 0.7, 0.9, 0.97, 1.0)


def collect(batch_dir: Path, cases_in: Path, poses: str,
            methods: list[str]) -> dict[str, list[tuple]]:
    """method → [(case, x, right, polyp view?, verdict polyp)] of the finished cases."""
    from colonmatch.run.record import load_run_record
    from colonmatch.scoring import load_score_dir, target_polyp
    from colonmatch.scoring.answers import verdict

    out = defaultdict(list)
    for res in sorted((batch_dir / "cases").glob(f"*__{poses}")):
        if not (res / "run.json").is_file():
            continue
        case = cases_in / res.name.rsplit("__", 1)[0]
        target = target_polyp(load_run_record(res).path("truth", res, case_dir=case))
        table = load_score_dir(res / "score")
        for m in table.methods:
            if m.name not in methods:
                continue
            v = verdict(m.name, m.sigma, table.polyp_ids)
            right = v.polyp_id == target
            x = np.inf if v.log_ratio is None else v.log_ratio
            out[m.name].append((res.name, x, right, target is not None, v.polyp_id))
    return out


def fit_logistic(x: np.ndarray, none: np.ndarray, y: np.ndarray,
                 l2: float = 1e-2) -> tuple[float, float, float]:
    """(a, b, c) maximising the likelihood of y (0/1) under sigmoid(a x + b + c none); a
    small ridge keeps a separable set finite (Newton's method)."""
    w = np.zeros(3)
    X = np.stack([x, np.ones_like(x), none.astype(float)], 1)
    for _ in range(200):
        p = 1 / (1 + np.exp(-X @ w))
        g = X.T @ (p - y) + l2 * w
        H = (X * (p * (1 - p))[:, None]).T @ X + l2 * np.eye(3)
        step = np.linalg.solve(H, g)
        w -= step
        if np.abs(step).max() < 1e-10:
            break
    return float(w[0]), float(w[1]), float(w[2])


def predict(w: tuple[float, float, float], x: np.ndarray, none: np.ndarray) -> np.ndarray:
    return 1 / (1 + np.exp(-(w[0] * x + w[1] + w[2] * none)))


def _share(y: np.ndarray) -> str:
    return f"{y.mean():.0%} of {len(y)}" if len(y) else "none"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("batch_dir", type=Path)
    ap.add_argument("--cases-in", type=Path, default=None)
    ap.add_argument("--poses", default="track")
    ap.add_argument("--methods", nargs="+", default=["matcher", "cpd"])
    args = ap.parse_args()
    rows = collect(args.batch_dir, args.cases_in or args.batch_dir.parent / "cases_in",
                   args.poses, args.methods)
    for name, r in rows.items():
        x = np.array([t[1] for t in r], float)
        y = np.array([t[2] for t in r], float)
        pos = np.array([t[3] for t in r])
        none = np.array([t[4] is None for t in r])
        x = np.where(np.isfinite(x), x, np.nanmax(x[np.isfinite(x)], initial=1.0))
        w = fit_logistic(x, none, y)
        print(f"\n{name} ({args.poses}): {len(r)} cases, {pos.sum()} polyp views, "
              f"{(~pos).sum()} fold views; CALIBRATION[{name!r}] = "
              f"({w[0]:.4g}, {w[1]:.4g}, {w[2]:.4g})")
        print(f"  right: polyp views {_share(y[pos])} (the target polyp), fold views "
              f"{_share(y[~pos])} (no reported polyp in view)")
        abstained = [t for t in r if t[3] and t[4] is None]
        wrong = [t for t in r if t[3] and not t[2] and t[4] is not None]
        print(f"  polyp views answered 'none': {len(abstained)}, answered a wrong polyp: "
              f"{len(wrong)}")
        # Leave-one-case-out confidences for the reliability table.
        p_loo = np.empty(len(r))
        for k in range(len(r)):
            keep = np.arange(len(r)) != k
            p_loo[k] = predict(fit_logistic(x[keep], none[keep], y[keep]), x[k], none[k])
        print(f"  in-sample: mean confidence {predict(w, x, none).mean():.2f}, right {y.mean():.0%}; "
              "the table's confidences leave each case out of the fit")
        print("  | stated confidence | cases | mean stated | right |")
        print("  |---|---|---|---|")
        for lo, hi in zip(BINS[:-1], BINS[1:], strict=True):
            sel = (p_loo >= lo) & ((p_loo < hi) | (hi == 1.0))
            if sel.any():
                print(f"  | {lo:.2f}–{hi:.2f} | {sel.sum()} | {p_loo[sel].mean():.2f} | "
                      f"{y[sel].mean():.0%} |")
        for t, p in zip(r, p_loo, strict=True):
            if not t[2]:
                print(f"    wrong: {t[0]} answer {'none' if t[4] is None else t[4]}, "
                      f"x {t[1]:.3f}, confidence {p:.2f}")


if __name__ == "__main__":
    main()
