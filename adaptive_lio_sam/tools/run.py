"""slam_run: the whole pipeline on one bag, like a launch file plus ``ros2 bag play``.

    slam_run BAG [--params YAML ...] [-p name:=value ...] [--lossless] [--out DIR] [--rate R]

Starts every node as its own process (image_projection, feature_extraction, imu_preintegration,
map_optimization, interval_policy), waits until they are connected, replays the bag with
bag_player, waits for the pipeline to finish, stops the nodes with SIGINT (they save on the way
out), and writes the run folder (its layout: :mod:`adaptive_lio_sam.runfolder`) and prints a
summary. SIGINT / SIGTERM at any moment stop the run and keep everything the nodes had; a node
that dies is noticed within ``_POLL_S``, the others are stopped and the folder is written
(exit 1). Where things go: checks of the bag before any node starts in :func:`main`; the node
graph in :func:`run_pipeline`; the run folder from a run's results in :func:`write_run`.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import cli
from ..config import ConfigError, Params, default_config_dir, load_params, write_params_yaml
from ..runfolder import Observations, RunFolder, RunFolderError
from ..runner.nodes import (
    CLEAN_EXITS,
    PIPELINE_NODES,
    TEARDOWN_ALARM_EXIT,
    NodeProcesses,
    child_env,
    exit_text,
    node_command,
    pipeline_graph,
    signal_name,
)

__all__ = ["main", "RunConfig", "RunEnd", "run_pipeline", "write_run", "PIPELINE_NODES"]

# how often slam_run looks whether a node died, s
_POLL_S = 0.2
# map_optimization saves the trajectory first, then the maps: a long bag's map takes a while
_MAP_SAVE_TIMEOUT_S = 60.0


@dataclass
class RunConfig:
    bag: Path
    param_files: list[Path]
    overrides: list[str]
    out_dir: Path
    lossless: bool = False
    rate: float = 1.0
    start: float = 0.0
    duration: float | None = None
    quiet: bool = False
    ready_timeout: float = 60.0
    ack_timeout: float = 20.0
    has_gps: bool = True
    extra_env: dict = field(default_factory=dict)


def _die(msg: str, code: int = 2) -> int:
    print(f"slam_run: error: {msg}", file=sys.stderr)
    return code


def find_ground_truth(bag: Path) -> Path | None:
    """``ground_truth*.txt`` inside a bag folder, or beside the bag (file or folder)."""
    places = ([bag] if bag.is_dir() else []) + [bag.parent]
    for d in places:
        hits = sorted(d.glob("ground_truth*.txt"))
        if hits:
            return hits[0]
    return None


@dataclass
class RunEnd:
    """How a run ended (metrics.json's ``run`` section, :data:`~adaptive_lio_sam.runfolder.RUN_KEYS`)."""

    status: str = "finished"          # finished | interrupted | node_failed | player_failed | start_failed
    signal: str | None = None         # SIGINT / SIGTERM that stopped it (or came during shutdown)
    failed_node: str | None = None
    message: str = ""

    def as_dict(self, exit_codes: dict[str, int | None]) -> dict:
        return {"status": self.status, "signal": self.signal, "failed_node": self.failed_node,
                "message": self.message, "exit_codes": exit_codes}


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM (the signal's name in ``args[0]``)."""


def _raise_interrupted(signum, frame) -> None:
    raise Interrupted(signal_name(signum))


def _node_failed(end: RunEnd, children: NodeProcesses, name: str, out: Path, when: str) -> None:
    code = children.procs[name].returncode
    end.status, end.failed_node = "node_failed", name
    end.message = f"{name} died {when} ({exit_text(code)}); see {out / 'logs' / (name + '.log')}"
    print(f"slam_run: {end.message}; stopping the other nodes and saving what they have:\n"
          f"{children.log_tail(name)}", file=sys.stderr, flush=True)


def _play(cfg: RunConfig, params: Params, folder: RunFolder, children: NodeProcesses,
          monitor, end: RunEnd) -> None:
    """Replay the bag and wait for the pipeline to drain; stops early when a node dies."""
    # every played topic needs all its subscribers matched before the first message: the
    # IMU feeds image projection and IMU preintegration
    wait = [f"{params.pointCloudTopic}=1", f"{params.imuTopic}=2"]
    if cfg.has_gps:
        wait.append(f"{params.gpsTopic}=1")
    argv = [sys.executable, "-m", "adaptive_lio_sam.nodes.bag_player", str(cfg.bag),
            "--rate", str(cfg.rate), "--summary", str(folder.player_summary),
            "--scan-topic", params.pointCloudTopic,
            "--topics", params.pointCloudTopic, params.imuTopic, params.gpsTopic,
            "--optional-topics", params.gpsTopic, "--wait-for-subscribers", *wait,
            "--ack-timeout", str(cfg.ack_timeout)]
    if cfg.start:
        argv += ["--start", str(cfg.start)]
    if cfg.duration is not None:
        argv += ["--duration", str(cfg.duration)]
    if cfg.lossless:
        argv.append("--lossless")
    if cfg.quiet:
        argv.append("--quiet")
    player = children.start("bag_player", argv, log=False)
    monitor.watch("bag_player", player)
    while player.poll() is None:
        dead = children.first_dead()
        if dead:
            return _node_failed(end, children, dead, folder.path, "while the bag played")
        time.sleep(_POLL_S)
    if player.returncode != 0:
        end.status = "player_failed"
        end.message = f"the bag player exited with {exit_text(player.returncode)}"
        print(f"slam_run: {end.message}", file=sys.stderr)
        return None
    monitor.wait_until_drained(quiet_seconds=3.0 if not cfg.lossless else 1.0, max_seconds=30.0,
                               stop=lambda: children.first_dead() is not None)
    dead = children.first_dead()
    if dead:
        _node_failed(end, children, dead, folder.path, "after the bag ended")
    return None


def _stop_all(children: NodeProcesses, monitor) -> None:
    """SIGINT to every process at once (each saves on its way out; after a signal mid-bag
    nothing new then reaches mapping), and wait: map_optimization saves the trajectory, then
    the maps (a long bag's map takes a while), the others only their counters."""
    if monitor is not None:
        monitor.stop_sampling()
    children.stop(["bag_player", *PIPELINE_NODES], timeout=_MAP_SAVE_TIMEOUT_S)


def run_pipeline(cfg: RunConfig, params: Params) -> int:
    """Run everything; returns the exit code (0; 1 when a node or the player failed; 130 on
    SIGINT / SIGTERM). The run folder holds what a user keeps whatever happens
    (:data:`~adaptive_lio_sam.runfolder.INTERRUPTED_FILES`)."""
    folder = RunFolder(cfg.out_dir)
    env = child_env(cfg.extra_env)
    children = NodeProcesses(folder.logs, env)
    end = RunEnd()
    monitor = None
    t_start = time.monotonic()
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in previous:
        signal.signal(sig, _raise_interrupted)
    try:
        folder.logs.mkdir(parents=True, exist_ok=True)
        params.savePCD = True
        params.savePCDDirectory = str(folder.path.resolve())
        if cfg.lossless:
            # the player publishes reliably: nothing may be lost in transport (under load a
            # best-effort IMU or GPS message was, and the results changed)
            params.sensorQosReliability = "reliable"
        write_params_yaml(params, folder.params)
        # (nothing of the pipeline runs before this point: pre-checks go in main())
        from ..runner.monitor import RunMonitor

        monitor = RunMonitor(params)
        for name in PIPELINE_NODES:
            children.start(name, node_command(name, folder.params))
        monitor.start(children.procs)
        if monitor.wait_for_graph(pipeline_graph(params), cfg.ready_timeout, children):
            _play(cfg, params, folder, children, monitor, end)
        elif children.first_dead():
            _node_failed(end, children, children.first_dead(), folder.path, "during start-up")
        else:
            end.status = "start_failed"
            end.message = (f"the pipeline did not come up within {cfg.ready_timeout:.0f} s; topics "
                           f"without their endpoints: {', '.join(monitor.missing_endpoints)}; "
                           f"see {folder.logs}")
            print(f"slam_run: error: {end.message}", file=sys.stderr)
    except KeyboardInterrupt as exc:
        end.status, end.signal = "interrupted", (exc.args[0] if exc.args else "SIGINT")
        print(f"\nslam_run: {end.signal}: stopping the nodes and saving what they have",
              file=sys.stderr, flush=True)
    finally:
        # the nodes are saving: another signal must not cut that short (each stop has a timeout)
        def _during_shutdown(signum, frame) -> None:
            end.signal = end.signal or signal_name(signum)
            print(f"slam_run: {signal_name(signum)} while saving: finishing the save first",
                  file=sys.stderr, flush=True)

        for sig in previous:
            signal.signal(sig, _during_shutdown)
        try:
            _stop_all(children, monitor)
            if monitor is not None:
                monitor.shutdown()
            children.close()
            obs = monitor.observations() if monitor is not None else Observations()
            exit_codes = {n: p.returncode for n, p in children.procs.items()}
            write_run(folder, cfg, params, obs, time.monotonic() - t_start, end, exit_codes)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    if end.signal:
        return 130
    if end.status != "finished":
        return 1
    for n in PIPELINE_NODES:
        if children.procs[n].returncode == TEARDOWN_ALARM_EXIT:
            print(f"slam_run: {n} saved its results, then its teardown hung; its alarm ended it "
                  "(nothing lost)", file=sys.stderr)
    failed = [n for n in PIPELINE_NODES if children.procs[n].returncode not in CLEAN_EXITS]
    for n in failed:
        print(f"slam_run: {n} exited with {exit_text(children.procs[n].returncode)} while "
              f"saving:\n{children.log_tail(n)}", file=sys.stderr)
    return 1 if failed else 0


def write_run(folder: RunFolder, cfg: RunConfig, params: Params, obs: Observations,
              wall_seconds: float, end: RunEnd, exit_codes: dict[str, int | None]) -> dict:
    """The run folder from the results of a run (the node graph's, or an in-process one):
    what a fault left missing, scan_outcomes.csv, metrics.json; prints the summary."""
    from ..runner.metrics import write_run_results

    return write_run_results(folder, params=params, obs=obs,
                             ground_truth=find_ground_truth(cfg.bag), wall_seconds=wall_seconds,
                             lossless=cfg.lossless, interrupted=end.status != "finished",
                             run=end.as_dict(exit_codes))


def check_bag_topics(bag: Path, params: Params) -> bool:
    """The bag must have the cloud and IMU topics the parameters name (a clear error listing
    what it has otherwise); returns whether it has the GPS topic."""
    from ..bagio import BagError, read_info

    try:
        info = read_info(bag)
    except BagError as exc:
        raise ValueError(str(exc)) from None
    names = {t.name.lstrip("/"): t for t in info.topics.values()}
    have = ", ".join(f"{t.name} ({t.msgtype})" for t in info.topics.values()) or "none"
    for param, want, msgtype in (("pointCloudTopic", params.pointCloudTopic, "sensor_msgs/msg/PointCloud2"),
                                 ("imuTopic", params.imuTopic, "sensor_msgs/msg/Imu")):
        topic = names.get(want.lstrip("/"))
        if topic is None:
            raise ValueError(f"the bag has no topic '{want}' ({param}); its topics: {have}. "
                             f"Set it with -p {param}:=<topic> or a --params file")
        if topic.msgtype != msgtype:
            raise ValueError(f"'{want}' ({param}) is {topic.msgtype}, expected {msgtype}")
    return params.gpsTopic.lstrip("/") in names


def _default_out(bag: Path, params: Params) -> Path:
    stamp = time.strftime("%Y%m%d_%H%M%S")
    policy = params.interval_policy.type
    name = bag.stem if bag.is_file() else bag.name
    return Path("runs") / f"{stamp}_{name}_{policy}"


def build_arg_parser() -> argparse.ArgumentParser:
    ap = cli.parser("slam_run", "Run the adaptive_lio_sam pipeline on a bag and write a run folder.")
    cli.add_bag_argument(ap)
    cli.add_parameter_arguments(ap)
    ap.add_argument("--lossless", action="store_true",
                    help="the player waits for the pipeline: no scan dropped, results independent of load")
    ap.add_argument("--offline", action="store_true",
                    help="the offline pipeline: every node's cores in this one process, no DDS, the "
                         "same run folder (and the same trajectory as --lossless)")
    ap.add_argument("--out", type=Path, help="run folder (default runs/<time>_<bag>_<policy>)")
    ap.add_argument("--rate", type=cli.positive_float, default=1.0, help="replay rate in real-time mode")
    ap.add_argument("--start", type=cli.non_negative_float, default=0.0, help="start offset into the bag, s")
    ap.add_argument("--duration", type=cli.positive_float, help="replay only this many seconds")
    ap.add_argument("--quiet", action="store_true", help="no progress line")
    ap.add_argument("--ready-timeout", type=cli.positive_float, default=60.0,
                    help="seconds for the nodes to connect")
    ap.add_argument("--no-check", action="store_true",
                    help="skip the bag doctor's fatal checks before the nodes start (scripts/check)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    # SIGTERM (a supervisor, `timeout`) stops a run like Ctrl-C: nodes save, metrics are written
    signal.signal(signal.SIGTERM, _raise_interrupted)
    signal.signal(signal.SIGINT, _raise_interrupted)
    try:
        if not args.bag.exists():
            return _die(f"bag {args.bag} does not exist")
        if args.offline and args.rate != 1.0:
            return _die("--rate sets the real-time replay speed; --offline runs as fast as it goes")
        files = args.params or [default_config_dir() / "params.yaml"]
        try:
            params = load_params(files, args.overrides)
        except ConfigError as exc:
            return _die(str(exc))
        # checks of the bag against the parameters, before any node starts
        if not args.no_check:  # the bag doctor (scripts/check)
            from ..bagcheck import fatal_problems
            if problems := fatal_problems(args.bag, params):
                # one line per problem, each naming what to set; the run does not start
                for problem in problems[:-1]:
                    print(problem, file=sys.stderr)
                return _die(f"{problems[-1].removeprefix('problem: ')} (nothing was started; "
                            "scripts/check BAG gives the whole report, --no-check skips it)")
        try:
            has_gps = check_bag_topics(args.bag, params)
        except ValueError as exc:
            return _die(str(exc))
        out = args.out or _default_out(args.bag, params)
        try:
            RunFolder(out).create()
        except RunFolderError as exc:
            return _die(str(exc))
    except KeyboardInterrupt as exc:
        print(f"slam_run: {exc.args[0] if exc.args else 'SIGINT'} before the run started: "
              "nothing was run", file=sys.stderr)
        return 130
    cfg = RunConfig(bag=args.bag, param_files=files, overrides=args.overrides, out_dir=out,
                    lossless=args.lossless, rate=args.rate, start=args.start,
                    duration=args.duration, quiet=args.quiet, ready_timeout=args.ready_timeout,
                    has_gps=has_gps)
    mode = "offline" if args.offline else "lossless" if args.lossless else f"real time x{args.rate:g}"
    print(f"slam_run: {args.bag} -> {out} (policy {params.interval_policy.type}, {mode})", flush=True)
    if args.offline:
        from ..run_results import write_offline_run

        return write_offline_run(cfg, params)
    return run_pipeline(cfg, params)


if __name__ == "__main__":
    raise SystemExit(main())
