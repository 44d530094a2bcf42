#!/usr/bin/env python3
"""Leave-one-source-out selection of the detector's defaults, and the cross-source table
(issue 30, part 3). Run through scripts/cross-source.sh.

Sources: our simulator's home test set and two randomized presets of it, and two
configurations of the independent MuJoCo generator (tools/physics-arm). For each source held
out, every candidate (a training configuration and a scoring configuration) is ranked on the
other sources only (mean AUROC over categories, averaged over those sources, training seed 1);
the winner is then reported on the held-out source over three training seeds, next to today's
default on every source.

Everything is cached under --work (generated files, bundles, reports): a run that stops goes
on where it stopped; delete a file to redo that step. Generated data is never committed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclasses.dataclass(frozen=True)
class Source:
    """One data set: a simulator preset or a physics-arm configuration, with its seed."""

    name: str
    generator: str  # "sim" or "physics"
    variant: str  # a `sentinel sim --preset` or a `physics_arm --config`
    seed: int


SOURCES = [
    Source("sim-home", "sim", "home", 7),
    Source("sim-builds", "sim", "builds", 21),
    Source("sim-wide", "sim", "wide", 22),
    Source("physics-ur5-b", "physics", "ur5-b", 2),
    Source("physics-ur10-a", "physics", "ur10-a", 3),
]

# The candidates, bounded so the whole run fits 90 minutes on two cores: training
# configurations need a model each, scoring configurations only a recalibration of one.
TRAINING = {
    "default": [],
    "no-target": ["--inputs", "torques+kinematics"],
}
SCORING = {
    "shape": [],
    "band": ["--error", "worst-channel+ripple+band"],
    "worst-channel": ["--error", "worst-channel"],
    "shape-smooth3": ["--smooth", "3"],
    "shape-spread": ["--family-scale", "spread"],
}
DEFAULT = ("default", "shape")
SEEDS = [1, 2, 3]
SELECTION_SEED = 1


class Run:
    """The cache and the commands of one cross-source run."""

    def __init__(self, work: Path, sentinel: Path, jobs: int):
        self.work = work
        self.sentinel = sentinel
        self.jobs = jobs
        self.key = work / "trainer.key"
        for sub in ("data", "models", "reports"):
            (work / sub).mkdir(parents=True, exist_ok=True)

    def log(self, text: str) -> None:
        print(f"[{time.strftime('%H:%M:%S')}] {text}", flush=True)

    def command(self, args: list[str], env: dict | None = None) -> None:
        started = time.monotonic()
        result = subprocess.run(
            args, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        if result.returncode != 0:
            sys.stderr.write(result.stdout[-4000:])
            raise SystemExit(f"failed ({result.returncode}): {' '.join(args)}")
        self.log(f"  {time.monotonic() - started:.0f} s: {' '.join(map(str, args[:4]))} ...")

    def signing_key(self) -> str:
        if not self.key.exists():
            self.command([str(self.sentinel), "keygen", "--out", str(self.key)])
        return str(self.key)

    def data(self, source: Source) -> Path:
        path = self.work / "data" / f"{source.name}.parquet"
        if path.exists():
            return path
        self.log(f"generating {source.name}")
        partial = path.with_suffix(".partial")
        if source.generator == "sim":
            out = self.work / "data" / f"{source.name}.d"
            self.command(
                [str(self.sentinel), "sim", "--robots", "1", "--seed", str(source.seed),
                 "--preset", source.variant, "--no-baseline", "--out", str(out)]
            )
            os.replace(out / "arm-01.parquet", partial)
        else:
            env = dict(os.environ, PYTHONPATH=str(ROOT / "tools" / "physics-arm"))
            self.command(
                [sys.executable, "-m", "physics_arm", "--config", source.variant,
                 "--seed", str(source.seed), "--jobs", str(self.jobs), "--out", str(partial)],
                env=env,
            )
        os.replace(partial, path)
        return path

    def bundle(self, source: Source, training: str, seed: int) -> Path:
        path = self.work / "models" / f"{source.name}-{training}-s{seed}.bundle"
        if path.exists():
            return path
        data = self.data(source)
        self.log(f"training {source.name} {training} seed {seed}")
        partial = path.with_suffix(".partial")
        self.command(
            [str(self.sentinel), "train", "--data", str(data), "--rate", "100",
             "--seed", str(seed), "--key", self.signing_key(), "--out", str(partial)]
            + TRAINING[training]
        )
        os.replace(partial, path)
        return path

    def report(self, source: Source, candidate: tuple[str, str], seed: int) -> dict:
        training, scoring = candidate
        path = self.work / "reports" / f"{source.name}-{training}-{scoring}-s{seed}.json"
        if not path.exists():
            bundle = self.bundle(source, training, seed)
            self.log(f"scoring {source.name} {training}/{scoring} seed {seed}")
            partial = path.with_suffix(".partial")
            self.command(
                [str(self.sentinel), "eval", "--data", str(self.data(source)), "--rate", "100",
                 "--model", str(bundle), "--recalibrate", "--seed", str(seed), "--no-plots",
                 "--report", str(partial)]
                + SCORING[scoring]
            )
            os.replace(partial, path)
        variant = json.loads(path.read_text())["variants"][0]["report"]
        return variant


def figures(report: dict) -> dict:
    """What the table shows of one report: AUROC per category and the operating point."""
    per_category = {c["name"]: 100.0 * c["auroc"] for c in report["per_category"] if c["samples"]}
    detected = [100.0 * c["detected"] for c in report["per_category"] if c["samples"]]
    return {
        "per_category": per_category,
        "mean_auroc": 100.0 * report["mean_auroc"],
        "alarmed": statistics.mean(detected),
        "false_alarms_per_hour": report["false_alarms_per_hour"],
        "normal_hours": report["normal_hours"],
    }


def spread(values: list[float]) -> str:
    mean = statistics.mean(values)
    if len(values) < 2:
        return f"{mean:.1f}"
    return f"{mean:.1f} ± {statistics.stdev(values):.1f}"


def over_seeds(run: Run, source: Source, candidate: tuple[str, str]) -> list[dict]:
    return [figures(run.report(source, candidate, seed)) for seed in SEEDS]


def select(run: Run, held_out: Source) -> tuple[tuple[str, str], dict]:
    """The candidate with the best mean AUROC on every source but `held_out` (seed 1)."""
    ranking = {}
    for training in TRAINING:
        for scoring in SCORING:
            candidate = (training, scoring)
            ranking[candidate] = statistics.mean(
                figures(run.report(s, candidate, SELECTION_SEED))["mean_auroc"]
                for s in SOURCES
                if s != held_out
            )
    best = max(ranking, key=ranking.get)
    return best, {"/".join(c): round(v, 2) for c, v in ranking.items()}


def table(rows: list[tuple[str, list[dict]]]) -> str:
    """Markdown: one column per (source, candidate), categories as rows, seeds' spread."""
    categories = list(rows[0][1][0]["per_category"])
    head = "| category | " + " | ".join(name for name, _ in rows) + " |"
    lines = [head, "|---" * (len(rows) + 1) + "|"]
    for category in categories:
        cells = [spread([r["per_category"].get(category, float("nan")) for r in runs]) for _, runs in rows]
        lines.append(f"| {category} | " + " | ".join(cells) + " |")
    for label, key in [
        ("**mean AUROC**", "mean_auroc"),
        ("alarmed at the threshold, % (single window)", "alarmed"),
        ("false alarms per hour", "false_alarms_per_hour"),
    ]:
        cells = [spread([r[key] for r in runs]) for _, runs in rows]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, default=ROOT / "cross-source",
                        help="cache of data, bundles and reports (ignored by git)")
    parser.add_argument("--sentinel", type=Path, default=ROOT / "target" / "release" / "sentinel")
    parser.add_argument("--jobs", type=int, default=2, help="physics-arm worker processes")
    args = parser.parse_args()
    run = Run(args.work, args.sentinel, args.jobs)
    started = time.monotonic()

    defaults = [(s.name, over_seeds(run, s, DEFAULT)) for s in SOURCES]
    selected = []
    rankings = {}
    for held_out in SOURCES:
        best, ranking = select(run, held_out)
        rankings[held_out.name] = {"chosen": "/".join(best), "validation_mean_auroc": ranking}
        selected.append((f"{held_out.name} ({'/'.join(best)})", over_seeds(run, held_out, best)))

    elapsed = time.monotonic() - started
    text = "\n\n".join([
        "# Cross-source table\n\nWritten by `scripts/cross-source.sh`; "
        f"this run took {elapsed / 60:.1f} min (cached steps excluded).",
        "## Today's default on every source (3 training seeds, mean ± sd)",
        table(defaults),
        "## Leave one source out: each source with the candidate chosen on the others",
        table(selected),
        "## Validation mean AUROC of every candidate, per held-out source (seed 1)",
        "```json\n" + json.dumps(rankings, indent=1) + "\n```",
    ])
    (args.work / "table.md").write_text(text + "\n")
    (args.work / "table.json").write_text(json.dumps(
        {"defaults": defaults, "selected": selected, "rankings": rankings}, indent=1))
    print(text)


if __name__ == "__main__":
    main()
