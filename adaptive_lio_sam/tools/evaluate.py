"""slam_evaluate: the thesis' evaluation (chapter 4) on any bag, in one command.

    slam_evaluate BAG [--params YAML ...] [-p name:=value ...]
                  [--policies static:0.1,static:2.0,threshold,adaptive,budget]
                  [--sweep 0.1,0.3,0.5,1,1.5,2,2.2] [--out DIR] [--realtime] [--rate R]
                  [--force] [--keep-maps] [--jobs N] [--offline] [--sensitivity] [--grid P.K=V,V]

Runs the whole ROS pipeline (slam_run's :func:`run_pipeline`) once per configuration: every
interval of the static sweep (thesis table 4.2) and every policy spec (table 4.3). A spec
``static:I`` is ``interval_policy.type static`` with ``mappingProcessInterval I``; ``threshold``,
``adaptive`` and ``budget`` layer ``config/policies/<name>.yaml`` on top of the user's
``--params``. A synthetic bag's own ``sim_params.yaml`` (inside the bag folder) is layered
after the user's files automatically. Replay is lossless by default (no scan dropped, results
independent of machine load); ``--realtime`` is the thesis' setting. ``--jobs N`` runs N
configurations at once, each in its own slam_run process and ROS_DOMAIN_ID; ``--offline`` runs
each in the offline pipeline (:mod:`adaptive_lio_sam.runner.evaluate_jobs`); ``--sensitivity``
adds each policy's main parameters at half and twice their value, one at a time.

Each run goes to ``<out>/runs/<label>/``; a run whose metrics.json exists is reused, so an
interrupted evaluation resumes when the same command is run again (``--force`` redoes every
run). Then :func:`adaptive_lio_sam.tools.report.build_report` writes report.md, the tables,
figures and summary.csv / summary.json in ``<out>/``.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import sys
import time
import traceback
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TextIO

from .. import cli
from ..config import (
    ConfigError,
    Params,
    default_config_dir,
    load_params,
    parse_override,
)
from ..report import (
    CONTEXT_FILE,
    ReportError,
    bag_end_stamp,
    build_report,
    diagnose,
    load_run,
    machine_info,
)
from ..report.format import duration
from ..runfolder import RunFolder
from ..runner.evaluate_jobs import cores_shared, domain_ids, record_run, run_parallel
from ..runner.evaluate_plan import (
    EvaluateError,
    RunSpec,
    bag_context,
    finished,
    parse_policies,
    parse_sweep,
    plan_runs,
    plan_sensitivity,
    reuse_conflict,
)

__all__ = ["main", "evaluate", "EvaluateError", "RunSpec", "parse_policies", "parse_sweep",
           "plan_runs", "DEFAULT_POLICIES", "DEFAULT_SWEEP"]

PROG = "slam_evaluate"
DEFAULT_POLICIES = "static:0.1,static:2.0,threshold,adaptive,budget"
DEFAULT_SWEEP = "0.1,0.3,0.5,1,1.5,2,2.2"
SIM_PARAMS = "sim_params.yaml"
# before any run finished: node start-up and shutdown of one run, s (measured ~15-20 s here)
_RUN_OVERHEAD_S = 20.0


# --------------------------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------------------------
def _bar(done: int, total: int, width: int = 20) -> str:
    filled = round(width * done / total) if total else width
    return "[" + "#" * filled + "-" * (width - filled) + "]"


@contextlib.contextmanager
def _output_to(path: Path) -> Iterator[None]:
    """Send this process's stdout/stderr, and its children's, to ``path`` (slam_run and its
    bag player print a screenful per run; the evaluation prints one line)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with path.open("a") as log:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])


def _result_text(run_dir: Path, context: dict) -> tuple[str, float | None]:
    """``"ATE 0.031 m, GPS 0.71 m, 1199 cycles"`` (or FAIL with the reason) and the run's wall s."""
    try:
        run = load_run(run_dir)
    except ReportError as exc:
        return f"unreadable: {exc}", None
    status, reasons = diagnose(run, bag_end_s=bag_end_stamp(run, context))
    s = run.summary
    parts = []
    if s.get("ate_rmse_m") is not None:
        parts.append(f"ATE {s['ate_rmse_m']:.3f} m")
    if (s.get("gps_error_m") or {}).get("rmse") is not None:
        parts.append(f"GPS {s['gps_error_m']['rmse']:.2f} m")
    if run.metrics:
        parts.append(f"{s.get('mapping_cycles', 0)} cycles, {s.get('mapping_time_total_s', 0):.1f} s mapping")
    text = ", ".join(parts)
    if status != "ok":
        more = f"; {len(reasons) - 1} more in the report" if len(reasons) > 1 else ""
        text = f"{status.upper()}: {reasons[0]}{more}"
    return text, s.get("wall_time_s", run.status.get("wall_s"))


# --------------------------------------------------------------------------------------------
# The evaluation
# --------------------------------------------------------------------------------------------
def run_one(r: RunSpec, run_dir: Path, bag: Path, params: Params, *, realtime: bool, rate: float,
            has_gps: bool, keep_maps: bool) -> tuple[int, float]:
    """One configuration into ``run_dir`` (emptied first) with slam_run's :func:`run_pipeline`,
    its output in ``logs/slam_run.log``, then ``run_status.json``; returns (exit code, wall s)."""
    from .run import RunConfig, run_pipeline

    folder = RunFolder(run_dir)
    if folder.exists():
        shutil.rmtree(folder.path)
    folder.logs.mkdir(parents=True)
    cfg = RunConfig(bag=bag, param_files=list(r.param_files), overrides=list(r.overrides),
                    out_dir=folder.path, lossless=not realtime, rate=rate, quiet=True, has_gps=has_gps)
    t0 = time.monotonic()
    with _output_to(folder.log("slam_run")):
        try:
            rc = run_pipeline(cfg, params)
        except Exception:
            traceback.print_exc()
            rc = 1
    wall = time.monotonic() - t0
    record_run(r, folder, bag, rc=rc, wall=wall, realtime=realtime, rate=rate, keep_maps=keep_maps)
    return rc, wall


def evaluate(bag: Path, out: Path, *, param_files: Sequence[Path] = (),
             overrides: Sequence[str] = (), policies: str = DEFAULT_POLICIES,
             sweep: str = DEFAULT_SWEEP, realtime: bool = False, rate: float = 1.0,
             force: bool = False, keep_maps: bool = False, command: Sequence[str] = (),
             stream: TextIO | None = None, jobs: int = 1, offline: bool = False,
             sensitivity: bool = False, grid: Sequence[str] = ()) -> int:
    """Run every configuration (reusing finished runs) and write the report; returns the exit
    code (0; 1 when a run could not run at all; 130 when interrupted). Bad input raises
    :class:`EvaluateError` before anything runs. ``jobs`` runs that many configurations at once
    (each in its own slam_run process and ROS_DOMAIN_ID); ``offline`` runs each in the offline
    pipeline (``slam_run --offline``: one process, no DDS). ``sensitivity`` (or ``grid`` items
    ``POLICY.PARAM=V1,V2``) adds each policy's parameter grid (runner.evaluate_plan)."""
    from .run import check_bag_topics, find_ground_truth

    stream = stream or sys.stdout

    def say(text: str, end: str = "\n") -> None:
        stream.write(text + end)
        stream.flush()

    bag = Path(bag)
    if not bag.exists():
        raise EvaluateError(f"bag {bag} does not exist: give a rosbag2 folder or a ROS 1 .bag file")
    if not (rate > 0 and math.isfinite(rate)):
        raise EvaluateError(f"--rate must be a positive number, got {rate}")
    if int(jobs) != jobs or jobs < 1:
        raise EvaluateError(f"--jobs must be a whole number >= 1, got {jobs}")
    if offline and realtime:
        raise EvaluateError("--offline runs the pipeline in one process, as fast as it goes: "
                            "it has no real-time replay; drop --realtime or --offline")
    domains = domain_ids(int(jobs)) if jobs > 1 and not offline else []
    for text in overrides:
        try:
            name, _ = parse_override(text)
        except ConfigError as exc:
            raise EvaluateError(str(exc)) from None
        if name == "interval_policy.type":
            raise EvaluateError("-p interval_policy.type: the policy of each run comes from "
                                "--policies / --sweep; remove this override")
    specs = parse_policies(policies)
    intervals = parse_sweep(sweep)
    files = [Path(p) for p in param_files] or [default_config_dir() / "params.yaml"]
    layered = []
    if bag.is_dir() and (bag / SIM_PARAMS).is_file():
        layered.append(bag / SIM_PARAMS)
    runs, sweep_labels, policy_labels = plan_runs(intervals, specs, files + layered, overrides)
    grid_points, grid_notes = [], []
    if sensitivity or grid:
        grid_runs, grid_points, grid_notes = plan_sensitivity(specs, files + layered, overrides, grid)
        runs += [r for r in grid_runs if r.label not in {x.label for x in runs}]
    params: dict[str, Params] = {}
    for r in runs:
        try:
            params[r.label] = load_params(r.param_files, r.overrides)
        except ConfigError as exc:
            raise EvaluateError(f"{r.label}: {exc}") from None
    context_bag = bag_context(bag)
    has_gps = True
    for p in {(p.pointCloudTopic, p.imuTopic, p.gpsTopic): p for p in params.values()}.values():
        try:
            has_gps = check_bag_topics(bag, p) and has_gps
        except ValueError as exc:
            raise EvaluateError(str(exc)) from None

    runs_dir = out / "runs"
    pending, reused = [], []
    for r in runs:
        run_dir = runs_dir / r.label
        if not force and finished(run_dir):
            why = reuse_conflict(run_dir, params[r.label], bag, realtime, rate)
            if why:
                raise EvaluateError(f"{run_dir} exists but {why}: rerun with --force to redo "
                                    "every run, or choose another --out")
            reused.append(r)
        else:
            pending.append(r)

    statics = [r for r in runs if r.label in policy_labels and r.interval is not None] or \
        [r for r in runs if r.interval is not None]
    baseline = min(statics, key=lambda r: r.interval).label if statics else None
    gt = find_ground_truth(bag)
    mode = "realtime" if realtime else "lossless"
    context = {
        "tool": PROG, "command": list(command) or [PROG, str(bag)],
        "created": time.strftime("%Y-%m-%d %H:%M:%S"), "bag": context_bag,
        "ground_truth": str(gt.resolve()) if gt else None, "mode": mode,
        "rate": rate if realtime else None,
        "runs": [{"label": r.label, "spec": r.spec, "policy": r.policy, "interval": r.interval,
                  "param_files": [str(p) for p in r.param_files], "overrides": list(r.overrides)}
                 for r in runs],
        "sweep": sweep_labels, "policies": policy_labels, "baseline": baseline,
        "layered_params": [str(p) for p in layered], "machine": machine_info(),
        "jobs": int(jobs), "pipeline": "offline" if offline else "node graph",
        "sensitivity": grid_points,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / CONTEXT_FILE).write_text(json.dumps(context, indent=2))

    bag_s = context_bag["duration_s"] or 1.0
    say(f"{PROG}: {bag} ({bag_s:.0f} s) -> {out}: {len(runs)} runs, {len(reused)} already done; "
        f"{'real time x' + format(rate, 'g') if realtime else 'lossless replay'}")
    for p in layered:
        say(f"{PROG}: layering {p} (the bag's own parameters) after "
            + ", ".join(str(f) for f in files))
    say(f"{PROG}: " + (f"ground truth {gt}" if gt else "no ground truth beside the bag: errors are vs GPS")
        + ("" if has_gps else "; the bag has no GPS topic: no error vs GPS"))
    for n in grid_notes:
        say(f"{PROG}: sensitivity: {n}")

    # ratio of wall time to bag time, from finished runs (a first guess before any)
    walls = [w for w in (_result_text(runs_dir / r.label, context)[1] for r in reused) if w]
    prior = (1.0 / rate if realtime else 1.0) + _RUN_OVERHEAD_S / bag_s
    code = 0
    done = 0
    interrupted = False
    tty = bool(getattr(stream, "isatty", lambda: False)())
    if jobs > 1 or offline:      # slam_run processes, several at once (runner/evaluate_jobs.py)
        for r in reused:
            done += 1
            say(f"{_bar(done, len(runs))} {done:>2}/{len(runs)} {r.label:<14} reused: "
                f"{_result_text(runs_dir / r.label, context)[0]}")
        if jobs > 1:
            shared = cores_shared(int(jobs), offline)
            say(f"{PROG}: {jobs} runs at once" + (f" on ROS_DOMAIN_ID {domains[0]}-{domains[-1]}"
                                                  if domains else "")
                + ("; fewer cores than their processes: overlapping runs are flagged "
                   "[shared cores]" if shared else ""))

        def on_done(r: RunSpec, run_dir: Path, wall: float, shared: bool, left: int) -> None:
            nonlocal done, code
            done += 1
            walls.append(wall)
            code = code if RunFolder(run_dir).metrics.exists() else 1
            eta = f"   ETA {duration(sum(walls) / len(walls) * left / jobs)}" if left else ""
            say(f"{_bar(done, len(runs))} {done:>2}/{len(runs)} {r.label:<14} {duration(wall)}: "
                f"{_result_text(run_dir, context)[0]}" + (" [shared cores]" if shared else "") + eta)

        interrupted = run_parallel(pending, bag=bag, runs_dir=runs_dir, jobs=int(jobs),
                                   domains=domains, offline=offline, realtime=realtime, rate=rate,
                                   keep_maps=keep_maps, on_done=on_done, say=lambda t: say(f"{PROG}: {t}"))
        if interrupted:
            say(f"{PROG}: interrupted after {done} of {len(runs)} runs; run the same command "
                "again to resume (finished runs are reused)")
    try:
        for r in [] if jobs > 1 or offline else runs:
            run_dir = runs_dir / r.label
            if r in reused:
                done += 1
                text, _ = _result_text(run_dir, context)
                say(f"{_bar(done, len(runs))} {done:>2}/{len(runs)} {r.label:<14} reused: {text}")
                continue
            remaining = len(pending) - pending.index(r)
            ratio = sum(walls) / (len(walls) * bag_s) if walls else prior
            if tty:
                say(f"{_bar(done, len(runs))} {done + 1:>2}/{len(runs)} {r.label:<14} running... "
                    f"ETA {duration(ratio * bag_s * remaining)}", end="\r")
            rc, wall = run_one(r, run_dir, bag, params[r.label], realtime=realtime, rate=rate,
                               has_gps=has_gps, keep_maps=keep_maps)
            if rc == 130:
                raise KeyboardInterrupt
            done += 1
            walls.append(wall)
            text, _ = _result_text(run_dir, context)
            if not RunFolder(run_dir).metrics.exists():
                code = 1
            left = len(pending) - pending.index(r) - 1
            eta = f"   ETA {duration(sum(walls) / (len(walls) * bag_s) * bag_s * left)}" if left else ""
            say(("\r\033[K" if tty else "") + f"{_bar(done, len(runs))} {done:>2}/{len(runs)} "
                f"{r.label:<14} {duration(wall)}: {text}{eta}")
    except KeyboardInterrupt:
        interrupted = True
        say(f"\n{PROG}: interrupted after {done} of {len(runs)} runs; run the same command "
            "again to resume (finished runs are reused)")
    try:
        report = build_report(out)
    except ReportError as exc:
        say(f"{PROG}: no report: {exc}")
        return 130 if interrupted else 1
    except KeyboardInterrupt:
        return 130
    say(f"{PROG}: report {report}" + (" (partial)" if interrupted else ""))
    return 130 if interrupted else code


def build_arg_parser() -> argparse.ArgumentParser:
    ap = cli.parser(PROG, "Reproduce the thesis' evaluation (tables 4.2 / 4.3, figures 4.2-4.11) "
                    "on a bag: one full pipeline run per configuration, then a report.")
    cli.add_bag_argument(ap)
    cli.add_parameter_arguments(ap, override_help="parameter override for every run (repeatable)")
    ap.add_argument("--policies", default=DEFAULT_POLICIES,
                    help=f"configurations compared in table 4.3 (default {DEFAULT_POLICIES})")
    ap.add_argument("--sweep", default=DEFAULT_SWEEP,
                    help=f"static intervals of table 4.2, s (default {DEFAULT_SWEEP}; '' for none)")
    ap.add_argument("--out", type=Path, help="evaluation folder (default runs/evaluate_<bag>_<mode>)")
    ap.add_argument("--realtime", action="store_true",
                    help="replay in real time (the thesis' setting; results depend on the machine)")
    ap.add_argument("--rate", type=float, default=None, help="real-time replay rate (with --realtime)")
    ap.add_argument("--force", action="store_true", help="redo runs that are already finished")
    ap.add_argument("--jobs", type=int, default=1, metavar="N",
                    help="run N configurations at once, each on its own ROS_DOMAIN_ID (this "
                         "shell's and the next N-1); CPU figures stay per run and are flagged "
                         "when runs shared cores")
    ap.add_argument("--offline", action="store_true",
                    help="run each configuration in the offline pipeline (slam_run --offline: one "
                         "process, no DDS, deterministic)")
    ap.add_argument("--sensitivity", action="store_true",
                    help="also run each policy's main parameters at half and twice their value, "
                         "one at a time (a figure and a table in the report)")
    ap.add_argument("--grid", action="append", default=[], metavar="POLICY.PARAM=V1,V2",
                    help="a sensitivity grid of your own instead (repeatable; implies --sensitivity)")
    ap.add_argument("--keep-maps", action="store_true",
                    help="keep each run's PCD maps (deleted by default: the report does not use them)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if args.rate is not None and not args.realtime:
        print(f"{PROG}: error: --rate sets the real-time replay speed: add --realtime (lossless "
              "replay runs as fast as the pipeline allows)", file=sys.stderr)
        return 2
    name = args.bag.stem if args.bag.is_file() else args.bag.name
    out = args.out or Path("runs") / f"evaluate_{name}_{'realtime' if args.realtime else 'lossless'}"
    try:
        return evaluate(args.bag, out, param_files=args.params, overrides=args.overrides,
                        policies=args.policies, sweep=args.sweep, realtime=args.realtime,
                        rate=args.rate if args.rate is not None else 1.0, force=args.force,
                        keep_maps=args.keep_maps, jobs=args.jobs, offline=args.offline,
                        sensitivity=args.sensitivity, grid=args.grid,
                        command=[PROG, *(sys.argv[1:] if argv is None else argv)])
    except EvaluateError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
