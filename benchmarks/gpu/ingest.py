"""Bring a GPU job's training results (``results-<tag>.tar.gz`` from train.sh) into the repo.

    python3 benchmarks/gpu/ingest.py /path/to/results-fig-pick-sim.tar.gz --why short --ship   # in the project venv

For every finished run in the tarball (it has ``DONE``), its record (``manifest.json``,
``metrics.csv``, ``DONE``) replaces the one under ``docs/runs/seed0/<exp>/train/<space>/seed<k>/``;
the record it replaces moves to ``docs/runs/superseded/<why>-<date>/`` (never deleted: the
docs cite them). ``--ship`` also copies seed 0's exported policy to
``plugins/policies/shipped/<Task>/<space>.npz``. Unfinished runs (no ``DONE``) go, with the
checkpoint train.sh packed for them (``resume-<tag>.tar.part-NN`` beside the tarball), to ``.resume/<exp>/`` (git-ignored), from where
``RESUME=.resume/<exp> bash benchmarks/gpu/train.sh`` continues them in a later job.

A run that trained fewer env steps than the record it would replace is refused (``--force``
overrides): a shorter rerun is not an improvement. The commands that rebuild the reports from
the new records are printed at the end; tests/test_committed_results.py fails until they ran.
"""

from __future__ import annotations

import argparse
import datetime as dt
import shutil
import sys
import tarfile
import tempfile
from pathlib import Path

from actionbench.core.errors import ResultsError
from actionbench.core.results import is_done, train_dir
from actionbench.plugins.report.results_io import read_manifest  # a bad manifest: ResultsError naming the file

REPO = Path(__file__).resolve().parents[2]
RECORD = ("manifest.json", "metrics.csv", "final_eval.json", "DONE")


def runs_in(tree: Path):
    """(experiment, space, seed, run dir, manifest, record path) for each run folder of a results tree; the record
    path is the run's core.results.train_dir relative to a results root, the same under docs/runs/seed0 and .resume."""
    for path in sorted(tree.glob(str(train_dir(Path(), "*", "*", "*")) + "/manifest.json")):
        run = path.parent
        if not run.name.removeprefix("seed").isdigit():
            continue  # not a run folder
        exp, space, seed = run.parents[2].name, run.parent.name, int(run.name.removeprefix("seed"))
        yield exp, space, seed, run, read_manifest(path), train_dir(Path(), exp, space, seed)


def resume_parts(tarball: Path) -> list[Path]:
    """``resume-<tag>.tar.part-NN`` beside ``results-<tag>.tar.gz``, in order (pack.sh)."""
    tag = tarball.name.removeprefix("results-").removesuffix(".tar.gz")
    return sorted(tarball.parent.glob(f"resume-{tag}.tar.part-*"))


def env_steps(manifest: dict) -> int:
    return int(manifest.get("env_steps") or 0)


def ingest(tarball: Path, why: str, ship: bool, force: bool, repo: Path = REPO, today: str | None = None) -> list[str]:
    today = today or dt.date.today().isoformat()
    records = repo / "docs" / "runs" / "seed0"
    superseded = repo / "docs" / "runs" / "superseded" / f"{why}-{today}"
    done, lines = [], []
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(tarball) as tf:
            tf.extractall(tmp, filter="data")
        parts = resume_parts(tarball)
        if parts:  # unfinished runs' checkpoints, packed apart by pack.sh in 15 MiB parts
            with tempfile.TemporaryFile() as joined:
                for part in parts:
                    joined.write(part.read_bytes())
                joined.seek(0)
                with tarfile.open(fileobj=joined) as tf:
                    tf.extractall(tmp, filter="data")
        try:
            runs = list(runs_in(Path(tmp)))
        except ResultsError as exc:  # name the tarball's member, not the temporary folder it was unpacked to
            raise ResultsError(str(exc).replace(tmp, f"{tarball}:")) from None
        # check every run before touching the repo, so a refusal leaves nothing half-moved
        for exp, space, seed, run, manifest, rel in runs:
            old = records / rel
            if is_done(run) and old.exists() and not force:
                steps, old_steps = env_steps(manifest), env_steps(read_manifest(old / "manifest.json"))
                if steps < old_steps:
                    sys.exit(f"error: {tarball}: {rel} trained {steps:,} env steps, fewer than "
                             f"the record's {old_steps:,} in {old}; nothing was changed (--force replaces it anyway)")
        for exp, space, seed, run, manifest, rel in runs:
            if not is_done(run):
                dest = repo / ".resume" / exp / rel
                shutil.copytree(run, dest, dirs_exist_ok=True)
                lines.append(f"unfinished {rel} at {env_steps(manifest):,} env steps -> {dest}")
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
                if (run / name).exists():  # final_eval.json: runs trained before it existed have none
                    shutil.copy2(run / name, old / name)
            lines.append(f"record   {rel}: {env_steps(manifest):,} env steps" + (f" (old record -> {superseded / rel})" if moved else ""))
            if ship and seed == 0:
                task = manifest["config"]["task"]["kind"]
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
    try:
        lines = ingest(args.tarball, args.why, args.ship, args.force)
    except ResultsError as exc:
        sys.exit(f"error: {exc}")
    for line in lines:
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
