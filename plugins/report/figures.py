"""Report figures (matplotlib, Agg backend), each written as PNG and PDF and stamped with
the experiment ID, the config hash and the manifest path.

- :func:`real_metric_figure`: one metric per action space over the real-protocol
  trials: a bar of the reproduced headline (success rate +- binomial s.e.) or the
  trials as dots with median and IQR, the paper's value as a black diamond.
- :func:`curves_figure`: learning curves of periodic deterministic evaluations, every
  seed thin, the median run (seed closest to the median final value) thick, as the paper
  draws them, one colour per action space; with three or more seeds also the median across
  seeds at each evaluation (dashed) and their interquartile band (shaded,
  :func:`seed_band`); one panel per (source, metric).
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from actionbench.core.provenance import atomic_write_bytes  # noqa: E402

from .stats import median_run  # noqa: E402

#: one colour per action space, in the paper's order dx, xdot, dq, v; others cycle on
COLOURS = {
    "ee_pose_increment": "#1f77b4",
    "ee_pose_velocity": "#ff7f0e",
    "joint_position_increment": "#2ca02c",
    "joint_velocity": "#d62728",
    "scripted_pick": "#7f7f7f",
}
_EXTRA = ["#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf"]


def colour(name: str, index: int = 0) -> str:
    return COLOURS.get(name) or _EXTRA[index % len(_EXTRA)]


def stamp(fig, text: str) -> None:
    fig.text(0.995, 0.004, text, ha="right", va="bottom", fontsize=5.5, color="0.35", family="monospace")


def save_figure(fig, out_dir: Path, stem: str) -> dict[str, Path]:
    """PNG (150 dpi) and PDF, written atomically; the PDF without a creation date."""
    out = {}
    for ext, kw in (("png", {"dpi": 150}), ("pdf", {"metadata": {"CreationDate": None}})):
        buf = io.BytesIO()
        fig.savefig(buf, format=ext, bbox_inches="tight", **kw)
        p = Path(out_dir) / f"{stem}.{ext}"
        atomic_write_bytes(p, buf.getvalue())
        out[f"{stem}.{ext}"] = p
    plt.close(fig)
    return out


@dataclass
class MetricSeries:
    """One row of a real table for one metric."""

    key: str  # row key (action space or policy name)
    label: str
    values: np.ndarray  # per trial (NaNs dropped by the caller)
    value: float  # headline
    spread: float  # s.e. or IQR
    paper: float = math.nan
    paper_spread: float = math.nan


def real_metric_figure(series: Sequence[MetricSeries], *, ylabel: str, title: str, bar: bool, stamp_text: str,
                       out_dir: Path, stem: str) -> dict[str, Path]:
    """``bar``: a bar of ``value`` +- ``spread`` (success rates); else trials as dots and
    the median with its quartile range. The paper's value is a black diamond."""
    fig, ax = plt.subplots(figsize=(max(3.2, 0.95 * len(series) + 1.4), 2.9))
    x = np.arange(len(series))
    rng = np.random.default_rng(0)  # jitter of the dots only
    for i, s in enumerate(series):
        c = colour(s.key, i)
        if bar:
            ax.bar(i, 0 if math.isnan(s.value) else s.value, width=0.6, color=c, alpha=0.8,
                   yerr=None if math.isnan(s.spread) else s.spread, capsize=3, label=None)
        else:
            v = np.asarray(s.values, dtype=float)
            if v.size:
                ax.scatter(i + rng.uniform(-0.15, 0.15, v.size), v, s=12, color=c, alpha=0.7, linewidths=0)
                q25, q75 = np.percentile(v, [25, 75])
                ax.errorbar(i + 0.28, s.value, yerr=[[s.value - q25], [q75 - s.value]], fmt="o", color=c,
                            ms=5, capsize=3, lw=1.4)
        if not math.isnan(s.paper):
            ax.errorbar(i - (0 if bar else 0.28), s.paper, yerr=None if math.isnan(s.paper_spread) or not bar else s.paper_spread,
                        fmt="D", color="black", ms=4.5, capsize=2, lw=0.8, zorder=5)
    ax.set_xticks(x, [s.label for s in series], fontsize=7)
    ax.set_ylabel(ylabel, fontsize=8)
    ax.set_title(title, fontsize=8.5)
    ax.tick_params(axis="y", labelsize=7)
    ax.grid(axis="y", alpha=0.3)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], marker="D", color="black", ls="", ms=4.5, label="paper")]
    handles.append(Line2D([], [], marker="s" if bar else "o", color="0.4", ls="", ms=5,
                          label="reproduced" + ("" if bar else " (median, IQR; dots: trials)")))
    ax.legend(handles=handles, fontsize=6.5, loc="best", frameon=False)
    stamp(fig, stamp_text)
    return save_figure(fig, out_dir, stem)


@dataclass
class Run:
    action_space: str
    seed: int
    steps: np.ndarray
    metrics: dict[str, np.ndarray]


@dataclass
class Panel:
    title: str
    metric: str  # column of metrics.csv
    ylabel: str
    runs: dict[str, list[Run]]  # action space -> runs
    labels: dict[str, str]  # action space -> legend label


def _final(run: Run, metric: str) -> float:
    v = run.metrics[metric]
    finite = v[~np.isnan(v)]
    return float(finite[-1]) if finite.size else math.nan


def median_runs(runs: Sequence[Run], metric: str) -> Run:
    return median_run([_final(r, metric) for r in runs], list(runs))


#: the fewest seeds a median and interquartile band is drawn for (two seeds have no inner quartiles)
BAND_MIN_SEEDS = 3


def seed_band(runs: Sequence[Run], metric: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """(steps, 25th percentile, median, 75th percentile) across ``runs`` of ``metric`` at the
    evaluation steps every run has a finite value at, or None with fewer than
    :data:`BAND_MIN_SEEDS` runs or no such step (runs of one batch share their steps; a run cut
    short limits the band to the steps it reached)."""
    if len(runs) < BAND_MIN_SEEDS:
        return None
    steps = None
    for r in runs:
        have = np.asarray(r.steps, dtype=float)[~np.isnan(r.metrics[metric])]
        steps = have if steps is None else np.intersect1d(steps, have)
    if steps is None or steps.size == 0:
        return None
    values = np.stack([np.asarray(r.metrics[metric], dtype=float)[np.searchsorted(r.steps, steps)] for r in runs])
    q25, q50, q75 = np.percentile(values, [25, 50, 75], axis=0)
    return steps, q25, q50, q75


def curves_figure(panels: Sequence[Panel], *, suptitle: str, stamp_text: str, out_dir: Path, stem: str,
                  ncols: int | None = None) -> dict[str, Path]:
    n = len(panels)
    ncols = ncols or n
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.3 * ncols, 2.7 * nrows + 0.5), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    legend = {}
    for ax, panel in zip(axes.ravel(), panels):
        for i, (space, runs) in enumerate(panel.runs.items()):
            c = colour(space, i)
            usable = [r for r in runs if np.any(~np.isnan(r.metrics[panel.metric]))]
            if not usable:
                continue
            best = median_runs(usable, panel.metric)
            for r in usable:
                y = r.metrics[panel.metric]
                thick = r is best
                # markers on the evaluations: a run with few of them is not read as a smooth curve
                line, = ax.plot(r.steps, y, color=c, lw=2.0 if thick else 0.7, alpha=1.0 if thick else 0.35,
                                marker="o", ms=3.0 if thick else 1.5, zorder=3 if thick else 2)
                if thick:
                    legend.setdefault(space, (line, panel.labels.get(space, space)))
            band = seed_band(usable, panel.metric)
            if band is not None:
                steps, q25, q50, q75 = band
                ax.fill_between(steps, q25, q75, color=c, alpha=0.15, lw=0, zorder=1)
                ax.plot(steps, q50, color=c, lw=1.0, ls="--", zorder=2.5)
        ax.set_title(panel.title, fontsize=8.5)
        ax.set_xlabel("environment steps", fontsize=7.5)
        ax.set_ylabel(panel.ylabel, fontsize=7.5)
        ax.tick_params(labelsize=7)
        ax.xaxis.get_offset_text().set_fontsize(6.5)
        ax.grid(alpha=0.3)
    if legend:
        fig.legend([h for h, _ in legend.values()], [lab for _, lab in legend.values()], loc="upper center",
                   ncol=min(len(legend), 5), fontsize=7.5, frameon=False, bbox_to_anchor=(0.5, 1.0))
    fig.suptitle(suptitle + "\nthin: every seed; thick: median run; 3 or more seeds: dashed median, shaded IQR "
                 "across seeds", fontsize=9, y=1.09 if legend else 1.03)
    fig.tight_layout()
    stamp(fig, stamp_text)
    return save_figure(fig, out_dir, stem)
