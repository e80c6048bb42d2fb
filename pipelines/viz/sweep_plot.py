"""``sweep.png``: the robustness sweep in the layout of the POMP paper's Figure 4, as matplotlib figures.

One row of two panels per sweep kind: success rate and average path length (moves, over
successes) against the ratio in percent, one line per method (POMP and partial-POMP), the mean
over the sweep's scenes, missing detections above false positives as in the paper. `plot_sweep`
draws what ``pomp-eval --sweep`` writes (``--sweep missing,false-positive``: the whole figure);
`plot_figure4` stacks the rows of several ``sweep.csv`` files, for sweeps run apart::

    python -m pipelines.viz.sweep_plot out/fig4_missing/sweep.csv out/fig4_fp/sweep.csv -o out/figure4.png
"""

from __future__ import annotations

import argparse
import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from common.atomic import atomic_path
from pipelines.viz.palette import SWEEP_KINDS, method_colour, method_label, mpl_colour

#: The x axis of each sweep kind.
AXIS_LABELS = {"missing": "missing detections (%)", "false-positive": "false positives (%)"}
#: Line style per method: the paper draws POMP solid and partial-POMP dashed.
STYLES = {"pomp": {"marker": "o", "linestyle": "-"}, "partial-pomp": {"marker": "s", "linestyle": "--"}, "random": {"marker": "^", "linestyle": ":"}}


def _value(v: Any) -> float:
    return float("nan") if v is None or v == "" else float(v)


def _draw_row(axes: Any, kind: str, rows: Sequence[dict[str, Any]], methods: Sequence[str], noise_model: str | None) -> None:
    for j, m in enumerate(methods):
        pts = sorted((_value(r["ratio"]), _value(r["sr"]), _value(r["apl"])) for r in rows if r["method"] == m and r["scene"] == "mean")
        xs = [100.0 * p[0] for p in pts]
        style = {"marker": "o", **STYLES.get(m, {}), "color": mpl_colour(method_colour(m, j))}
        axes[0].plot(xs, [p[1] for p in pts], label=method_label(m), **style)
        axes[1].plot(xs, [p[2] for p in pts], label=method_label(m), **style)
    label = AXIS_LABELS.get(kind, f"{kind} (%)")
    suffix = f" ({noise_model})" if noise_model else ""
    axes[0].set(xlabel=label, ylabel="success rate (SR)", ylim=(0, 1.05), title=f"SR, {SWEEP_KINDS.get(kind, kind)}{suffix}")
    axes[1].set(xlabel=label, ylabel="average path length (APL, moves)", title=f"APL, {SWEEP_KINDS.get(kind, kind)}{suffix}")
    axes[1].set_ylim(bottom=0)
    for ax in axes:
        ax.set_xticks([0, 20, 40, 60, 80])
        ax.grid(alpha=0.3)
        ax.legend()


def _save(fig: Any, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)


def _kind_order(kind: str) -> int:
    return list(SWEEP_KINDS).index(kind) if kind in SWEEP_KINDS else len(SWEEP_KINDS)


def plot_sweep(path: Path, rows: Sequence[dict[str, Any]], methods: Sequence[str] = ("pomp", "partial-pomp"), noise_model: str | None = None) -> None:
    """sweep.png: per sweep kind in `rows` (missing detections first, as in the paper), a row of
    success rate and APL (mean over scenes) against the ratio, one line per method of `methods`
    present in the rows; `noise_model` (else each kind's rows' own) titles the panels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_kind: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_kind.setdefault(r["kind"], []).append(r)
    if not by_kind:
        raise ValueError("no sweep rows to plot")
    kinds = sorted(by_kind, key=_kind_order)
    fig, axes = plt.subplots(len(kinds), 2, figsize=(9, 3.6 * len(kinds)), squeeze=False)
    for row, kind in zip(axes, kinds):
        part = by_kind[kind]
        present = [m for m in methods if any(r["method"] == m for r in part)]
        _draw_row(row, kind, part, present, noise_model or part[0].get("noise_model") or None)
    _save(fig, path)


def plot_figure4(sweep_csvs: Sequence[Path], path: Path, methods: Sequence[str] = ("pomp", "partial-pomp")) -> None:
    """The paper's Figure 4 from ``sweep.csv`` files (e.g. of one-kind sweeps run apart): one row
    per sweep kind, missing detections first."""
    rows = [r for f in sweep_csvs for r in csv.DictReader(Path(f).read_text().splitlines())]
    if not rows:
        raise ValueError("no sweep rows in " + ", ".join(map(str, sweep_csvs)))
    plot_sweep(path, rows, methods)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="The POMP paper's Figure 4 from pomp-eval sweep.csv files.")
    parser.add_argument("sweep_csv", nargs="+", type=Path)
    parser.add_argument("-o", "--output", type=Path, required=True)
    args = parser.parse_args(argv)
    plot_figure4(args.sweep_csv, args.output)
    print(args.output)


if __name__ == "__main__":
    main()
