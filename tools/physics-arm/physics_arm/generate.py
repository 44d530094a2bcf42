"""`python3 -m physics_arm`: writes a voraus-AD parquet file of one simulated robot: training
normals from its first recording run, then a later run with test normals and the anomalies
interleaved, as a plant would record them."""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import build, faults, program, sim, voraus

#: voraus-AD's `setting` of training normals; Sentinel's test normals; anomalies
#: (`sentinel_dataset::voraus`).
TRAIN_SETTING, TEST_NORMAL_SETTING, ANOMALY_SETTING = 72, 73, 1


@dataclass(frozen=True)
class Config:
    """A named configuration: the arm and how its builds, sensors and programs vary."""

    arm: str
    sensor_noise: float  # N m, big axes (wrists a third)
    stribeck: float  # largest static-friction excess, share of Coulomb
    station_stiffness: float  # N m/rad of the mount (wobbling lowers it)
    program_spread: float  # rad between programs of this configuration
    spot_jitter: float  # rad between cycles
    tempo_jitter: float  # share of a phase's duration between cycles
    summary: str


CONFIGS = {
    "ur5-a": Config("ur5", 0.04, 0.4, 3e5, 0.05, 0.015, 0.03,
                    "UR5, quiet sensors, mild Stribeck friction, stiff station"),
    "ur5-b": Config("ur5", 0.09, 0.9, 1.5e5, 0.12, 0.03, 0.06,
                    "UR5, noisy sensors, strong Stribeck friction, softer station, varied programs"),
    "ur10-a": Config("ur10", 0.06, 0.6, 4e5, 0.08, 0.02, 0.04,
                     "UR10 (larger arm, 2.2x the friction), moderate noise"),
}


@dataclass(frozen=True)
class Job:
    """One cycle to simulate: everything it needs, so workers need no shared state."""

    index: int
    seed: np.random.SeedSequence
    category: int
    setting: int
    warmth: float
    offsets_a: np.ndarray
    offsets_b: np.ndarray


# A worker's robot, built once per process by `_init` (the engine's model is not picklable).
_ROBOT: sim.Robot | None = None
_CONFIG: Config | None = None
_PROGRAM: program.Program | None = None
_RATE = 100.0


def _robot_of(config: Config, seed: int) -> tuple[sim.Robot, program.Program]:
    rng = np.random.default_rng([seed, 0])
    b = build.draw(config.arm, rng, sensor_noise=config.sensor_noise, stribeck=config.stribeck,
                   station_stiffness=config.station_stiffness)
    return sim.Robot(b), program.Program.variant(rng, config.program_spread)


def _init(config: Config, seed: int, rate: float) -> None:
    global _ROBOT, _CONFIG, _PROGRAM, _RATE
    _CONFIG, _RATE = config, rate
    _ROBOT, _PROGRAM = _robot_of(config, seed)


def _simulate(job: Job) -> tuple[int, dict]:
    rng = np.random.default_rng(job.seed)
    cycle = program.plan(_PROGRAM, rng, sim.DT, spot_jitter=_CONFIG.spot_jitter,
                         tempo_jitter=_CONFIG.tempo_jitter)
    fault = faults.draw(job.category, rng, cycle)
    rec = _ROBOT.run(cycle, fault, warmth=job.warmth, rate=_RATE, rng=rng)
    b = _ROBOT.build
    a = np.column_stack([sim.measure(rec.joint_torque[:, k], b.sensors_a[k], job.offsets_a[k], rng)
                         for k in range(6)])
    bb = np.column_stack([sim.measure(rec.joint_torque[:, k], b.sensors_b[k], job.offsets_b[k], rng)
                          for k in range(6)])
    cols = voraus.columns(rec, a, bb, sample=job.index, category=job.category, setting=job.setting)
    return job.index, cols



def jobs(config: Config, seed: int, *, train: int, test_normals: int, per_category: int
         ) -> list[Job]:
    """The file's cycles in recording order: the training run, then the test run."""
    robot, _ = _robot_of(config, seed)
    b = robot.build
    rng = np.random.default_rng([seed, 1])
    test = [faults.NORMAL] * test_normals + [c for c in faults.CATEGORIES for _ in range(per_category)]
    rng.shuffle(test)
    plan = [(faults.NORMAL, TRAIN_SETTING, 0, i) for i in range(train)]
    plan += [(c, TEST_NORMAL_SETTING if c == faults.NORMAL else ANOMALY_SETTING, 1, i)
             for i, c in enumerate(test)]
    base_a = np.array([s.offset for s in b.sensors_a])
    base_b = np.array([s.offset for s in b.sensors_b])
    drift_a = np.array([s.drift_per_cycle for s in b.sensors_a])
    drift_b = np.array([s.drift_per_cycle for s in b.sensors_b])
    thermal_a = np.array([s.thermal for s in b.sensors_a])
    thermal_b = np.array([s.thermal for s in b.sensors_b])
    walk_a, walk_b = base_a.copy(), base_b.copy()
    seeds = np.random.SeedSequence([seed, 2]).spawn(len(plan))
    out = []
    for index, ((category, setting, run, in_run), s) in enumerate(zip(plan, seeds)):
        if in_run == 0 and run > 0:
            # Between runs the drive re-zeroes its sensors, not exactly.
            walk_a = base_a + rng.normal(0, 2 * drift_a)
            walk_b = base_b + rng.normal(0, 2 * drift_b)
        walk_a = walk_a + rng.normal(0, drift_a)
        walk_b = walk_b + rng.normal(0, drift_b)
        warmth = 1.0 - np.exp(-in_run / b.warmup_cycles)
        # A cold sensor reads off by its thermal offset, settling as the run warms up.
        out.append(Job(index, s, category, setting, warmth,
                       walk_a + (1.0 - warmth) * thermal_a, walk_b + (1.0 - warmth) * thermal_b))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python3 -m physics_arm",
        description="Simulate one robot arm in MuJoCo (a UR arm from example-robot-data) "
        "doing pick-and-place, with the twelve voraus-AD anomalies modelled in the engine, and "
        "write a voraus-AD parquet file (training normals, then test normals and anomalies).",
    )
    parser.add_argument("--out", type=Path, required=True, help="the parquet file to write")
    parser.add_argument("--config", choices=sorted(CONFIGS), default="ur5-a",
                        help="; ".join(f"{k}: {v.summary}" for k, v in CONFIGS.items()))
    parser.add_argument("--seed", type=int, default=1, help="robot build and every draw")
    parser.add_argument("--train", type=int, default=72, help="training normal cycles")
    parser.add_argument("--test-normals", type=int, default=60, help="test normal cycles")
    parser.add_argument("--per-category", type=int, default=10,
                        help="anomalous cycles per category (12 categories)")
    parser.add_argument("--rate", type=float, default=100.0, choices=[100.0, 50.0, 25.0, 10.0],
                        help="frames per second written")
    parser.add_argument("--jobs", type=int, default=max(1, multiprocessing.cpu_count()),
                        help="worker processes")
    args = parser.parse_args(argv)
    if min(args.train, args.test_normals, args.per_category) < 0:
        parser.error("counts must not be negative")
    if args.train + args.test_normals + args.per_category == 0:
        parser.error("nothing to generate: --train, --test-normals and --per-category are all 0")
    if args.jobs < 1:
        parser.error("--jobs must be at least 1")
    config = CONFIGS[args.config]
    todo = jobs(config, args.seed, train=args.train, test_normals=args.test_normals,
                per_category=args.per_category)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    partial = args.out.with_suffix(".partial")
    writer = voraus.Writer(partial)
    started = time.monotonic()
    done: dict[int, dict] = {}
    next_index = 0
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(args.jobs, initializer=_init, initargs=(config, args.seed, args.rate)) as pool:
        for index, cols in pool.imap_unordered(_simulate, todo, chunksize=1):
            done[index] = cols
            while next_index in done:
                writer.write(done.pop(next_index))
                next_index += 1
            bar = int(30 * next_index / len(todo))
            print(f"\r[{'#' * bar}{'.' * (30 - bar)}] {next_index}/{len(todo)} cycles, "
                  f"{time.monotonic() - started:.0f} s", end="", file=sys.stderr, flush=True)
    writer.close()
    partial.replace(args.out)
    print(f"\n{args.out}: {len(todo)} samples ({args.config}, seed {args.seed})", file=sys.stderr)
    return 0
