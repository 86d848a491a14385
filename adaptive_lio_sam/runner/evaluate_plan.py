"""slam_evaluate's plan: the configurations to run (policy specs, the static sweep and the
sensitivity grid), the bag's summary, and whether a finished run folder can be reused for one
of them."""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ..config import (
    ConfigError,
    Params,
    default_config_dir,
    flatten_params,
    load_params,
    params_from_flat,
    read_param_yaml,
)
from ..report import run_label
from ..runfolder import RunFolder, RunFolderError

__all__ = ["EvaluateError", "RunSpec", "parse_policies", "parse_sweep", "plan_runs", "finished",
           "reuse_conflict", "bag_context", "parse_grid", "plan_sensitivity", "SENSITIVITY_GRID",
           "SENSITIVITY_FACTORS"]

# the parameters slam_run sets itself for every run, never a reason to redo one: where its
# folder is, and the sensor QoS of lossless replay (the replay mode is compared on its own)
_LOCATION_PARAMS = ("savePCD", "savePCDDirectory", "sensorQosReliability")
# --sensitivity: each policy type's main parameters (README "Interval policies"), changed one at
# a time from the policy's file: numbers to SENSITIVITY_FACTORS times their value there, words
# to the listed alternatives
SENSITIVITY_FACTORS = (0.5, 2.0)
SENSITIVITY_GRID: dict[str, dict[str, tuple[str, ...] | None]] = {
    "threshold": {"long_interval": None, "combine": ("or", "and")},
    "adaptive": {"alpha": None, "beta": None, "max_interval": None},
    "budget": {"cpu_share": None, "window": None},
    "innovation": {"translation_tolerance": None, "rotation_tolerance": None, "max_interval": None},
}


class EvaluateError(ValueError):
    """Bad evaluation input; the message names it and says what to do."""


@dataclass(frozen=True)
class RunSpec:
    """One configuration to run: its folder label, policy, and the parameter layers."""

    label: str
    policy: str
    interval: float | None
    param_files: tuple[Path, ...]
    overrides: tuple[str, ...]

    @property
    def spec(self) -> str:
        return f"static:{self.interval:g}" if self.interval is not None else self.policy


def _policy_dir() -> Path:
    return default_config_dir() / "policies"


def _positive(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise EvaluateError(f"{what} {text!r} is not a number") from None
    if not (value > 0 and math.isfinite(value)):
        raise EvaluateError(f"{what} {text!r} must be a positive number of seconds")
    return value


def parse_policies(text: str, policy_dir: Path | None = None) -> list[tuple[str, float | None]]:
    """``"static:0.1,adaptive"`` -> ``[("static", 0.1), ("adaptive", None)]``; a name other
    than ``static:I`` needs ``<policy_dir>/<name>.yaml``."""
    policy_dir = policy_dir or _policy_dir()
    known = sorted(p.stem for p in policy_dir.glob("*.yaml") if p.stem != "static")
    out: list[tuple[str, float | None]] = []
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        name, sep, value = item.partition(":")
        if name == "static":
            if not sep or not value.strip():
                raise EvaluateError(f"policy spec {item!r}: static needs its interval, e.g. static:0.1")
            out.append(("static", _positive(value.strip(), f"policy spec {item!r}: interval")))
        elif not sep and name in known:
            out.append((name, None))
        else:
            raise EvaluateError(f"unknown policy spec {item!r}: use static:I (I in s) or one of "
                                + ", ".join(known) + f" (the files of {policy_dir})")
    if not out:
        raise EvaluateError("--policies is empty: name at least one, e.g. static:0.1,adaptive")
    return out


def parse_sweep(text: str) -> list[float]:
    """``"0.1,0.3,1"`` -> ``[0.1, 0.3, 1.0]`` (sorted, no duplicates); ``""`` or ``"none"``: no sweep."""
    if text.strip().lower() in ("", "none"):
        return []
    values = {_positive(s.strip(), "sweep interval") for s in text.split(",") if s.strip()}
    return sorted(values)


def plan_runs(sweep: Sequence[float], policies: Sequence[tuple[str, float | None]],
              param_files: Sequence[Path], overrides: Sequence[str],
              policy_dir: Path | None = None) -> tuple[list[RunSpec], list[str], list[str]]:
    """Every distinct configuration once (the sweep first, ascending), with the labels of
    the sweep and of the compared policies: ``(runs, sweep_labels, policy_labels)``."""
    policy_dir = policy_dir or _policy_dir()
    runs: dict[str, RunSpec] = {}

    def add(policy: str, interval: float | None) -> str:
        label = run_label(policy, interval)
        if label not in runs:
            files = tuple(param_files) + (policy_dir / f"{policy}.yaml",)
            extra = ("interval_policy.type:=static", f"mappingProcessInterval:={interval!r}") \
                if policy == "static" else ()
            runs[label] = RunSpec(label, policy, interval, files, tuple(overrides) + extra)
        return label

    sweep_labels = [add("static", i) for i in sweep]
    policy_labels = list(dict.fromkeys(add(p, i) for p, i in policies))
    return list(runs.values()), sweep_labels, policy_labels


# --------------------------------------------------------------------------------------------
# The sensitivity grid
# --------------------------------------------------------------------------------------------
def parse_grid(items: Sequence[str]) -> dict[tuple[str, str], list[str]]:
    """``["budget.cpu_share=0.15,0.6"]`` -> ``{("budget", "cpu_share"): ["0.15", "0.6"]}``."""
    out: dict[tuple[str, str], list[str]] = {}
    for item in items:
        name, sep, values = item.partition("=")
        policy, dot, param = name.strip().partition(".")
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not sep or not dot or not policy or not param or not vals:
            raise EvaluateError(f"--grid {item!r}: expected POLICY.PARAM=V1,V2 (e.g. "
                                "budget.cpu_share=0.15,0.6)")
        out.setdefault((policy, param), []).extend(vals)
    return out


def _grid_values(base: object, given: Sequence[str] | None,
                 alternatives: tuple[str, ...] | None) -> list[object]:
    if given is not None:
        kind = type(base) if isinstance(base, (int, float, str)) and not isinstance(base, bool) else str
        try:
            return [kind(float(v)) if kind is int else kind(v) for v in given]
        except ValueError:
            raise EvaluateError(f"--grid value {given!r}: not a {kind.__name__}") from None
    if alternatives is not None:
        return list(alternatives)
    if isinstance(base, bool) or not isinstance(base, (int, float)):
        return []
    return [max(1, round(base * f)) if isinstance(base, int) else base * f
            for f in SENSITIVITY_FACTORS]


def plan_sensitivity(policies: Sequence[tuple[str, float | None]], param_files: Sequence[Path],
                     overrides: Sequence[str], grid: Sequence[str] = (),
                     policy_dir: Path | None = None
                     ) -> tuple[list[RunSpec], list[dict], list[str]]:
    """The sensitivity runs of every non-static policy in ``policies``: each main parameter of
    its type (:data:`SENSITIVITY_GRID`; ``grid`` items ``POLICY.PARAM=V1,V2`` replace it) set
    to each other value, one parameter at a time. Returns ``(runs, points, notes)``: ``points``
    label every grid point (``policy``, ``param``, ``value``; the policy's own run with
    ``param`` None), ``notes`` the values the policy's validation refused (skipped)."""
    policy_dir = policy_dir or _policy_dir()
    chosen = parse_grid(grid)
    names = [p for p, _ in policies if p != "static"]
    for policy, param in chosen:
        if policy not in names:
            raise EvaluateError(f"--grid {policy}.{param}: {policy} is not among --policies "
                                f"({', '.join(names) or 'no non-static policy'})")
    runs: list[RunSpec] = []
    points: list[dict] = []
    notes: list[str] = []
    for name in dict.fromkeys(names):
        if chosen and not any(p == name for p, _ in chosen):
            continue
        files = tuple(param_files) + (policy_dir / f"{name}.yaml",)
        try:
            params = load_params(files, overrides)
        except ConfigError as exc:
            raise EvaluateError(f"{name}: {exc}") from None
        kind = params.interval_policy.type
        flat = flatten_params(params)
        wanted = {param: None for p, param in chosen if p == name} if chosen else \
            dict(SENSITIVITY_GRID.get(kind, {}))
        points.append({"label": run_label(name), "policy": name, "param": None, "value": None})
        for param, alternatives in wanted.items():
            key = f"interval_policy.{kind}.{param}"
            if key not in flat:
                known = sorted(k.rsplit(".", 1)[1] for k in flat
                               if k.startswith(f"interval_policy.{kind}."))
                raise EvaluateError(f"--grid {name}.{param}: the {kind} policy has no parameter "
                                    f"{param!r}; its parameters: {', '.join(known)}")
            base = flat[key]
            for value in _grid_values(base, chosen.get((name, param)), alternatives):
                if value == base:
                    continue           # the policy's own run
                text = f"{value:g}" if isinstance(value, float) else str(value)
                label = f"{name}.{param}={text}"
                extra = (f"{key}:={value!r}" if not isinstance(value, str) else f"{key}:={value}",)
                try:
                    load_params(files, tuple(overrides) + extra)
                except ConfigError as exc:
                    notes.append(f"{label} skipped: {exc}")
                    continue
                runs.append(RunSpec(label, name, None, files, tuple(overrides) + extra))
                points.append({"label": label, "policy": name, "param": param, "value": value})
    return runs, points, notes


# --------------------------------------------------------------------------------------------
# The bag and the reuse of finished runs
# --------------------------------------------------------------------------------------------
def _comparable(values: dict) -> dict:
    return {k: v for k, v in values.items() if k not in _LOCATION_PARAMS}


def bag_context(bag: Path) -> dict:
    """The bag's summary for evaluation.json (storage, span, topics with their rates)."""
    from ..bagio import BagError, read_info

    try:
        info = read_info(bag)
    except BagError as exc:
        raise EvaluateError(str(exc)) from None
    dur = info.duration_s
    return {"path": str(bag), "storage": info.storage, "duration_s": dur,
            "start_s": info.start_ns * 1e-9, "end_s": info.end_ns * 1e-9,
            "message_count": info.message_count,
            "topics": [{"name": t.name, "type": t.msgtype, "count": t.count,
                        "rate_hz": t.count / dur if dur > 0 else None}
                       for t in sorted(info.topics.values(), key=lambda t: t.name)]}


def finished(run_dir: Path) -> bool:
    return RunFolder(run_dir).is_finished()


def reuse_conflict(run_dir: Path, params: Params, bag: Path, realtime: bool, rate: float) -> str | None:
    """Why the finished run in ``run_dir`` does not match the requested one (None: it does)."""
    try:
        done = flatten_params(params_from_flat(read_param_yaml(RunFolder(run_dir).params),
                                               strict=False))
    except (ConfigError, OSError) as exc:
        return f"its params_effective.yaml cannot be read ({exc})"
    want = flatten_params(params)
    diff = [k for k in _comparable(want) if want[k] != done.get(k)]
    if diff:
        shown = ", ".join(f"{k}: {done.get(k)!r} -> {want[k]!r}" for k in diff[:4])
        return f"it was made with other parameters ({shown}{', ...' if len(diff) > 4 else ''})"
    try:
        status = RunFolder(run_dir).read_status()
    except RunFolderError:
        status = {}
    if status:
        if status.get("bag") and Path(status["bag"]) != bag.resolve():
            return f"it was made from another bag ({status['bag']})"
        if status.get("mode") != ("realtime" if realtime else "lossless"):
            return f"it was made in {status.get('mode')} mode"
        if realtime and status.get("rate") != rate:
            return f"it was made at rate {status.get('rate')}"
    return None
