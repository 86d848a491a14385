"""The node processes of slam_run: their command lines, environment, logs, the graph they form
before a bag may play, and an orderly (bounded) stop."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from ..config import Params, default_config_dir
from ..topics import (
    DESKEW_CLOUD_INFO,
    FEATURE_CLOUD_INFO,
    MAPPING_ODOMETRY_INCREMENTAL,
    MAPPING_POSE_COVARIANCE,
    META_SUFFIX,
    POLICY_INTERVAL,
    SCAN_STATUS,
    imu_incremental_topic,
)

__all__ = ["PIPELINE_NODES", "NodeProcesses", "child_env", "node_command", "pipeline_graph",
           "exit_text", "signal_name", "CLEAN_EXITS", "TEARDOWN_ALARM_EXIT"]

PIPELINE_NODES = ("image_projection", "feature_extraction", "imu_preintegration",
                  "map_optimization", "interval_policy")
# slam_run repeats its SIGINT this often to a process that has not ended
_SIGINT_RESEND_S = 3.0
# a node's SIGALRM is its teardown alarm, armed only after its results were saved
# (nodes/base.py: a teardown stuck in C code that holds the GIL)
TEARDOWN_ALARM_EXIT = -signal.SIGALRM
# how a node that saved its results ends: normally, by slam_run's SIGINT (-2 from Popen, 130
# from a shell), or by its teardown alarm
CLEAN_EXITS = (0, -signal.SIGINT, 130, TEARDOWN_ALARM_EXIT)


def child_env(extra_env: dict | None = None) -> dict:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(default_config_dir() / "fastdds_shm.xml"))
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra_env or {})
    return env


class NodeProcesses:
    """The node processes, their logs, and an orderly shutdown."""

    def __init__(self, log_dir: Path, env: dict) -> None:
        self.log_dir = log_dir
        self.env = env
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: list = []

    def start(self, name: str, argv: list[str], *, log: bool = True) -> subprocess.Popen:
        """Start a process, its output in ``<log_dir>/<name>.log`` (or slam_run's own with
        ``log=False``), in its own session: a terminal's Ctrl-C goes to slam_run only, which
        stops it. A SIGINT / SIGTERM that comes meanwhile is held until the process is in
        ``procs``: raised half-way it would leave a process nobody stops."""
        held: list[int] = []
        previous = {s: signal.signal(s, lambda signum, frame: held.append(signum))
                    for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            out = open(self.log_dir / f"{name}.log", "w") if log else None
            if out is not None:
                self._logs.append(out)
            proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT if log else None,
                                    env=self.env, start_new_session=True)
            self.procs[name] = proc
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
        if held:
            os.kill(os.getpid(), held[0])   # delivered now, to the handler that was there
        return proc

    def dead(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is not None]

    def first_dead(self, names: tuple[str, ...] = PIPELINE_NODES) -> str | None:
        """The first of ``names`` that has exited (before slam_run stops them: a fault)."""
        return next((n for n in names if n in self.procs and self.procs[n].poll() is not None), None)

    def stop(self, names: list[str] | None = None, timeout: float = 60.0,
             resend_s: float = _SIGINT_RESEND_S) -> None:
        """SIGINT to every process, again every ``resend_s`` to those still running (one that
        arrives while Python imports can be swallowed: "Exception ignored in ... _ModuleLock
        cb ... KeyboardInterrupt", and the node then ran until slam_run's timeout; a repeated
        SIGINT is harmless to a node that is saving, see nodes/base.py), then SIGTERM and
        SIGKILL to one still there after ``timeout``."""
        names = list(self.procs) if names is None else names
        deadline = time.monotonic() + timeout
        running = [self.procs[n] for n in names if n in self.procs]
        while True:
            running = [p for p in running if p.poll() is None]
            if not running or time.monotonic() >= deadline:
                break
            for p in running:
                p.send_signal(signal.SIGINT)
            until = min(deadline, time.monotonic() + resend_s)
            while time.monotonic() < until and any(p.poll() is None for p in running):
                time.sleep(0.05)
        for n in names:
            p = self.procs.get(n)
            if p is None:
                continue
            try:
                p.wait(timeout=0.1)
            except subprocess.TimeoutExpired:
                print(f"slam_run: {n} did not stop within {timeout:.0f} s of SIGINT; terminating it",
                      file=sys.stderr, flush=True)
                p.terminate()
                try:
                    p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    p.kill()
                    try:
                        p.wait(timeout=5)   # reaped: its exit code says it was killed
                    except subprocess.TimeoutExpired:
                        pass

    def close(self) -> None:
        for log in self._logs:
            log.close()

    def log_tail(self, name: str, lines: int = 8) -> str:
        try:
            text = (self.log_dir / f"{name}.log").read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join("    " + s for s in text[-lines:])


def pipeline_graph(params: Params) -> dict[str, tuple[int, int]]:
    """topic -> (publishers, subscribers) the running pipeline has before the bag starts."""
    meta = META_SUFFIX
    return {
        params.pointCloudTopic: (0, 1),
        params.imuTopic: (0, 2),
        DESKEW_CLOUD_INFO: (1, 1), DESKEW_CLOUD_INFO + meta: (1, 1),
        FEATURE_CLOUD_INFO: (1, 1), FEATURE_CLOUD_INFO + meta: (1, 1),
        MAPPING_ODOMETRY_INCREMENTAL: (1, 1),
        imu_incremental_topic(params.odomTopic): (1, 1),
        MAPPING_POSE_COVARIANCE: (1, 1),
        POLICY_INTERVAL: (1, 1),
        SCAN_STATUS: (3, 1),
    }


def node_command(name: str, params_file: Path) -> list[str]:
    """The node's process. ``SLAM_RUN_PROFILE=<node>[,<node>...]`` runs those nodes under
    cProfile, writing ``<params folder>/logs/<node>.prof`` (for developers)."""
    args = ["--ros-args", "--params-file", str(params_file)]
    if name in os.environ.get("SLAM_RUN_PROFILE", "").split(","):
        prof = params_file.parent / "logs" / f"{name}.prof"
        return [sys.executable, "-m", "cProfile", "-o", str(prof), "-m",
                f"adaptive_lio_sam.nodes.{name}", *args]
    return [sys.executable, "-m", f"adaptive_lio_sam.nodes.{name}", *args]


def signal_name(signum: int) -> str:
    return signal.Signals(signum).name


def exit_text(code: int | None) -> str:
    if code is not None and code < 0:
        return f"exit code {code} (killed by {signal_name(-code)})"
    return f"exit code {code}"
