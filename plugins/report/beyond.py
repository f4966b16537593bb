"""Experiments beyond the paper, shown in the paper experiment's own report.

A registered experiment that ``extends`` a paper experiment, is of the same kind and lists
only action spaces beyond the paper's four (``labels.beyond_paper``) is that experiment's
*companion*: ``fig-pick-sim-beyond`` trains the torque action spaces under fig-pick-sim's
protocol, ``table-real-pick-beyond`` evaluates them under table-real-pick's. The paper
experiment's report adds the companion's results as extra rows, each marked "beyond the
paper", when they exist, and says in a note where they would be when they do not. The
companion keeps its own config hash (its manifests are checked against it); the paper
experiment's config and hash do not change.
"""

from __future__ import annotations

from actionbench.core.errors import ConfigError
from actionbench.core.registry import get_registry

from .labels import beyond_paper


def companions(cfg) -> list:
    """The configs of ``cfg``'s companion experiments, in registry order."""
    from actionbench.core.experiments import load_experiment

    out = []
    for exp in get_registry().names("experiment"):
        if exp == cfg.id:
            continue
        try:
            other, _ = load_experiment(exp)
        except ConfigError:  # a broken file is reported by `actionbench validate`, not by another experiment's report
            continue
        if (other.extends == cfg.id and other.kind == cfg.kind and other.action_spaces
                and all(beyond_paper(a.kind) for a in other.action_spaces)):
            out.append(other)
    return out
