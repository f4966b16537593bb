"""The paper's findings about a training figure, checked against the final values across seeds.

An experiment's config states what the paper says about its figure (``findings``,
:class:`actionbench.core.config.Finding`): each finding claims an order of the action
spaces on one metric of the training runs (``ascending``/``descending``: every action space
of a group below/above every one of each later group, the spaces not named forming a last
group), or that their values lie in a range (``within``). The report checks each one on
the numbers of its final-value table, per action space the IQM across seeds of the final
evaluation and its 95 % percentile bootstrap CI over seeds (``stats.summarize(x, IQM)``),
and gives a verdict by one rule (:func:`verdict`):

- **does not hold**: the IQMs break the claim (a tie breaks an order: "shortest" means
  shorter);
- **holds**: the IQMs keep the claim and so do the intervals: the CIs of every pair of
  action spaces the claim orders do not overlap (touching counts as overlap), or, for
  ``within``, every CI lies inside the range;
- **holds on the IQM, but the 95 % CIs overlap** (``within``: "but a 95 % CI reaches outside
  the range"): the IQMs keep it, the intervals do not separate it;
- where an action space has one seed it has no interval: the verdict says "1 seed: no
  interval" beside "holds" or "does not hold" (naming the space where others have more);
- **not checked**: an action space the claim names has no final value.

Only the experiment's own action spaces are compared (companions beyond the paper are not
part of the paper's claims). The table is ``<ID>-findings``, one row per finding (a figure
experiment: per finding and source experiment).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from . import stats as S
from .labels import CURVES, short_label
from .tables import Cell, Column, Table

HOLDS = "holds"
DOES_NOT_HOLD = "does not hold"
CIS_OVERLAP = "holds on the IQM, but the 95 % CIs overlap"
CI_OUTSIDE = "holds on the IQM, but a 95 % CI reaches outside the range"
NO_INTERVAL = "1 seed: no interval"
NOT_CHECKED = "not checked"

RULE = ("Values: per action space, the IQM across seeds of the final evaluation [95 % percentile bootstrap CI over "
        "seeds], the numbers of the final-value table. Verdict: 'does not hold' where the IQMs break the claim (a tie "
        "breaks an order); 'holds' where the IQMs keep it and the CIs of every pair it orders do not overlap (a range: "
        "every CI inside it); 'holds on the IQM, but ...' where only the IQMs keep it; '1 seed: no interval' where an "
        "action space has a single seed. Only the experiment's own action spaces are compared; for an ordering the "
        "spaces a claim does not name form its last group.")


@dataclass(frozen=True)
class Verdict:
    text: str  # HOLDS, DOES_NOT_HOLD, CIS_OVERLAP, CI_OUTSIDE or NOT_CHECKED, with NO_INTERVAL where it applies
    why: str  # which values break it or which intervals overlap; "" where it holds


def ordered_groups(finding, spaces: Sequence[str]) -> list[list[str]]:
    """The finding's groups in the claimed order, then (orderings) the spaces it does not name."""
    groups = [list(g) for g in finding.groups]
    if finding.claim != "within":
        named = {s for g in groups for s in g}
        rest = [s for s in spaces if s not in named]
        if rest:
            groups.append(rest)
    return groups


def claim_text(finding, spaces: Sequence[str]) -> str:
    """The claim in symbols: 'lowest: v', 'δx < δq < {ẋ, v}', '{δx, ẋ, δq, v} in [0.98, 1.00]'."""
    def group(g):
        names = [short_label(s) for s in g]
        return names[0] if len(names) == 1 else "{" + ", ".join(names) + "}"

    if finding.claim == "within":
        lo, hi = finding.range
        return f"{group(finding.groups[0])} in [{lo:g}, {hi:g}]"
    if len(finding.groups) == 1:
        word = "lowest" if finding.claim == "ascending" else "highest"
        return f"{word}: {group(finding.groups[0])}"
    sign = " < " if finding.claim == "ascending" else " > "
    return sign.join(group(g) for g in ordered_groups(finding, spaces))


def _no_ci(s: S.Summary) -> bool:
    return math.isnan(s.ci_low) or math.isnan(s.ci_high)


def verdict(finding, values: dict[str, S.Summary], spaces: Sequence[str], digits: int = 2) -> Verdict:
    """The verdict of ``finding`` on ``values`` (action space -> IQM summary across seeds)."""
    groups = ordered_groups(finding, spaces)
    named = [s for g in groups for s in g]
    # a named space may be one the experiment does not train (a copy narrowed to fewer spaces)
    order = list(spaces) + [s for s in named if s not in spaces]
    missing = [s for s in order if s in named and (s not in values or values[s].n == 0)]
    if missing:
        return Verdict(NOT_CHECKED, "no final value of " + ", ".join(short_label(s) for s in missing))
    single = [s for s in named if values[s].n < 2 or _no_ci(values[s])]

    def shown(s):
        return f"{short_label(s)} {S.fmt(values[s].value, digits)}"

    if finding.claim == "within":
        lo, hi = finding.range
        out = [s for s in named if not lo <= values[s].value <= hi]
        if out:
            return _marked(DOES_NOT_HOLD, single, named, ", ".join(shown(s) for s in out) + f" outside [{lo:g}, {hi:g}]")
        if single:
            return _marked(HOLDS, single, named, "")
        wide = [s for s in named if not lo <= values[s].ci_low <= values[s].ci_high <= hi]
        if wide:
            return Verdict(CI_OUTSIDE, "CI of " + ", ".join(
                f"{short_label(s)} {S.fmt_ci(values[s].ci_low, values[s].ci_high, digits)}" for s in wide)
                + f" not inside [{lo:g}, {hi:g}]")
        return Verdict(HOLDS, "")
    up = finding.claim == "ascending"
    pairs = [(a, b) for i, g in enumerate(groups) for h in groups[i + 1:] for a in g for b in h]
    broken = [(a, b) for a, b in pairs if not (values[a].value < values[b].value if up else values[a].value > values[b].value)]
    if broken:
        sign = " ≥ " if up else " ≤ "
        return _marked(DOES_NOT_HOLD, single, named, "; ".join(_pair(a, b, values, sign, digits) for a, b in broken))
    if single:
        return _marked(HOLDS, single, named, "")
    overlap = [(a, b) for a, b in pairs
               if not (values[a].ci_high < values[b].ci_low if up else values[a].ci_low > values[b].ci_high)]
    if overlap:
        return Verdict(CIS_OVERLAP, "CIs overlap: " + "; ".join(f"{short_label(a)} and {short_label(b)}" for a, b in overlap))
    return Verdict(HOLDS, "")


def _pair(a: str, b: str, values: dict[str, S.Summary], sign: str, digits: int) -> str:
    """'v 0.003 ≥ δq 0.000': a broken pair with as many decimals as it takes (up to 6) for two
    different values not to print alike, so that the reason never reads as '0.00 ≥ 0.00'."""
    x, y = values[a].value, values[b].value
    while digits < 6 and x != y and S.fmt(x, digits) == S.fmt(y, digits):
        digits += 1
    return f"{short_label(a)} {S.fmt(x, digits)}{sign}{short_label(b)} {S.fmt(y, digits)}"


def _marked(text: str, single: list[str], named: list[str], why: str) -> Verdict:
    """``text`` with the note that some action spaces have a single seed, so no interval."""
    if not single:
        return Verdict(text, why)
    if len(single) == len(named):
        return Verdict(f"{text} ({NO_INTERVAL})", why)
    return Verdict(f"{text} ({', '.join(short_label(s) for s in single)}: 1 seed, no interval)", why)


def final_values(runs: dict[str, list], metric: str) -> dict[str, np.ndarray]:
    """Action space -> each run's final value of ``metric`` (the last finite evaluation)."""
    from .figures import _final

    return {space: np.asarray([_final(r, metric) for r in rs], dtype=float) for space, rs in runs.items()}


def judge(finding, finals: dict[str, Sequence[float]], spaces: Sequence[str], digits: int = 2):
    """(action space -> IQM summary, verdict) of ``finding`` on per-seed final values."""
    values = {s: S.summarize(finals[s], S.IQM) for s in spaces if s in finals}
    return values, verdict(finding, values, spaces, digits)


def findings_table(rep, name: str, title: str, cfg, groups: list[tuple[str, Any, dict]]) -> Table:
    """One row per finding of ``cfg`` (and, for a figure, per source it is checked on): the
    claim, the values per action space it rests on, the seeds, the verdict and why."""
    spaces = [a.kind for a in cfg.action_spaces]
    figure = cfg.kind == "figure"
    cols = [Column("key", "key", csv_only=True)]
    if figure:
        cols.append(Column("source", "Experiment", align="l"))
    cols += [Column("finding", "Finding", align="l"), Column("metric", "Metric", align="l"),
             Column("claim", "Claim", align="l")]
    cols += [Column(s, f"{short_label(s)}: IQM [95% CI]", numbers=("iqm", "ci_low", "ci_high", "seeds")) for s in spaces]
    cols += [Column("seeds", "Seeds", numbers=("min", "max")), Column("verdict", "Verdict", align="l"),
             Column("why", "Why", align="l")]
    cols += [Column(k, k, csv_only=True) for k in ("metric_column", "text", "where")]
    rows, notes = [], []
    for i, f in enumerate(cfg.findings):
        fid = f"F{i + 1}"
        notes.append(f'{fid} ({f.where}): "{f.text}"')
        digits = 3 if "success" in f.metric else 2
        for src_id, _, runs in groups:
            if figure and f.sources and src_id not in f.sources:
                continue
            values, v = judge(f, final_values(runs, f.metric), spaces, digits)
            row: dict[str, Any] = {"key": fid, "source": src_id, "finding": fid, "metric": CURVES.get(f.metric, (f.metric,))[0],
                                   "claim": claim_text(f, spaces), "verdict": v.text, "why": v.why,
                                   "metric_column": f.metric, "text": f.text, "where": f.where}
            for s in spaces:
                x = values.get(s)
                if x is None or x.n == 0:
                    row[s] = Cell("–", {"iqm": math.nan, "ci_low": math.nan, "ci_high": math.nan, "seeds": 0})
                    continue
                ci = "" if _no_ci(x) else " " + S.fmt_ci(x.ci_low, x.ci_high, digits)
                row[s] = Cell(S.fmt(x.value, digits) + ci, {"iqm": x.value, "ci_low": x.ci_low, "ci_high": x.ci_high, "seeds": x.n})
            n = [values[s].n if s in values else 0 for g in ordered_groups(f, spaces) for s in g]
            lo, hi = min(n), max(n)
            row["seeds"] = Cell(str(lo) if lo == hi else f"{lo}–{hi}", {"min": lo, "max": hi})
            rows.append(row)
    if any(n.startswith("⚠") for n in rep.notes):  # the verdicts rest on those runs too
        notes.append("The values include the runs flagged ⚠ in index.md's notes, as they are.")
    return Table(name, title, cols, rows, rep.hash, rep.manifest_text, [RULE] + notes)
