"""Bring a device call's training results (``results-<tag>.tar.gz`` from train.sh) into the repo.

    python3 benchmarks/gpu/ingest.py /path/to/results-fig-pick-sim.tar.gz --why short --ship

For every finished run in the tarball (it has ``DONE``), its record (``manifest.json``,
``metrics.csv``, ``DONE``) replaces the one under ``docs/runs/seed0/<exp>/train/<space>/seed<k>/``;
the record it replaces moves to ``docs/runs/superseded/<why>-<date>/`` (never deleted: the
README's history cites them). ``--ship`` also copies seed 0's exported policy to
``plugins/policies/shipped/<Task>/<space>.npz``. Unfinished runs (no ``DONE``) go, with the
checkpoint train.sh packed for them, to ``.resume/<exp>/`` (git-ignored), from where
``RESUME=.resume/<exp> bash benchmarks/gpu/train.sh`` continues them in a later session.

A run that trained fewer env steps than the record it would replace is refused (``--force``
overrides): a shorter rerun is not an improvement. The commands that rebuild the reports from
the new records are printed at the end; tests/test_committed_results.py fails until they ran.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import shutil
import sys
import tarfile
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
RECORD = ("manifest.json", "metrics.csv", "DONE")


def runs_in(tree: Path):
    """(experiment, space, seed dir name, run dir) for each run folder of a results tree."""
    for manifest in sorted(tree.glob("*/train/*/seed*/manifest.json")):
        run = manifest.parent
        yield run.parents[2].name, run.parent.name, run.name, run


def env_steps(run: Path) -> int:
    try:
        return int(json.loads((run / "manifest.json").read_text()).get("env_steps") or 0)
    except (OSError, ValueError):
        return 0


def ingest(tarball: Path, why: str, ship: bool, force: bool, repo: Path = REPO, today: str | None = None) -> list[str]:
    today = today or dt.date.today().isoformat()
    records = repo / "docs" / "runs" / "seed0"
    superseded = repo / "docs" / "runs" / "superseded" / f"{why}-{today}"
    done, lines = [], []
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(tarball) as tf:
            tf.extractall(tmp, filter="data")
        runs = list(runs_in(Path(tmp)))
        # check every run before touching the repo, so a refusal leaves nothing half-moved
        for exp, space, seed, run in runs:
            old = records / exp / "train" / space / seed
            if (run / "DONE").exists() and old.exists() and env_steps(run) < env_steps(old) and not force:
                sys.exit(f"error: {tarball}: {exp}/train/{space}/{seed} trained {env_steps(run):,} env steps, fewer than "
                         f"the record's {env_steps(old):,} in {old}; nothing was changed (--force replaces it anyway)")
        for exp, space, seed, run in runs:
            rel = Path(exp) / "train" / space / seed
            if not (run / "DONE").exists():
                dest = repo / ".resume" / exp / rel
                shutil.copytree(run, dest, dirs_exist_ok=True)
                lines.append(f"unfinished {rel} at {env_steps(run):,} env steps -> {dest}")
                continue
            old = records / rel
            moved = old.exists()
            if moved:
                (superseded / rel).mkdir(parents=True, exist_ok=True)
                for name in RECORD:
                    if (old / name).exists():
                        shutil.move(str(old / name), superseded / rel / name)
            old.mkdir(parents=True, exist_ok=True)
            for name in RECORD:
                shutil.copy2(run / name, old / name)
            lines.append(f"record   {rel}: {env_steps(run):,} env steps" + (f" (old record -> {superseded / rel})" if moved else ""))
            if ship and seed == "seed0":
                task = json.loads((run / "manifest.json").read_text())["config"]["task"]["kind"]
                target = repo / "plugins" / "policies" / "shipped" / task / f"{space}.npz"
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(run / "policy.npz", target)
                lines.append(f"shipped  {target.relative_to(repo)}")
            done.append(exp)
    for exp in sorted(set(done)):
        lines.append(f"next: actionbench report {exp} --results docs/runs/seed0 --partial --out docs/reports/{exp}")
    if done:
        lines.append("next: actionbench report fig-collision-jerk --results docs/runs/seed0 --partial --out docs/reports/fig-collision-jerk")
        if ship:
            lines.append("next: actionbench reproduce table-real-pick --out docs/reports   # and table-real-push for push policies")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("tarball", type=Path)
    ap.add_argument("--why", required=True, help="names docs/runs/superseded/<why>-<date>/ (e.g. short, stale-mass-dr)")
    ap.add_argument("--ship", action="store_true", help="copy seed 0's policy.npz into plugins/policies/shipped/")
    ap.add_argument("--force", action="store_true", help="replace a record even with a shorter run")
    args = ap.parse_args(argv)
    if not args.tarball.is_file():
        sys.exit(f"error: {args.tarball}: no such file")
    for line in ingest(args.tarball, args.why, args.ship, args.force):
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
