"""The report's figures, one small function each (matplotlib Figure objects on the Agg
canvas: no pyplot state, no display). Each returns the PNG's path, or None without data."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..core.interval_policy import sigmoid_interval
from ..core.metrics import MetricsError, Trajectory, gps_error, trajectory_errors
from ..runfolder import RunFolder
from .format import finite
from .runs import POLICY_MAX_KEYS, RunRecord
from .tables import present

__all__ = ["plot_covariance", "plot_orientation_rate_map", "plot_intervals", "plot_sigmoid",
           "plot_cpu", "plot_memory", "plot_error", "plot_trajectories", "colors_of",
           "error_key"]

# --------------------------------------------------------------------------------------------
# Figures (matplotlib Figure objects with the Agg canvas: no pyplot state, no display)
# --------------------------------------------------------------------------------------------
def _figure(nrows: int = 1, height: float = 4.0, width: float = 8.0):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height * nrows), layout="constrained")
    axes = fig.subplots(nrows, 1, squeeze=False)[:, 0]
    return fig, axes


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=110)
    return path


def colors_of(runs: Sequence[RunRecord]) -> dict[str, Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return {r.label: cmap(i % 10) for i, r in enumerate(runs)}


def _keyframe_series(run: RunRecord, key: str) -> tuple[np.ndarray, np.ndarray]:
    rows = [(c["stamp"], c[key]) for c in run.series.get("cycles") or run.cycles
            if c.get(key) is not None and c.get("stamp") is not None]
    if not rows:
        return np.zeros(0), np.zeros(0)
    a = np.asarray(rows, float)
    return a[:, 0], a[:, 1]


def plot_covariance(runs: Sequence[RunRecord], key: str, t0: float, path: Path,
                    colors: dict[str, Any]) -> Path | None:
    """Figures 4.2 / 4.3: ``trPCov`` or ``trOCov`` at every keyframe over bag time."""
    fig, (ax,) = _figure()
    drawn, values = False, []
    for r in runs:
        t, v = _keyframe_series(r, key)
        if t.size:
            ax.plot(t - t0, v, color=colors[r.label], lw=1.2, label=r.display)
            values.append(v)
            drawn = True
    if not drawn:
        return None
    v = np.concatenate(values)
    pos = v[v > 0]
    if pos.size and pos.max() / pos.min() > 100:
        ax.set_yscale("log")
    unit = "m²" if key == "trPCov" else "rad²"
    ax.set(xlabel="bag time (s)", ylabel=f"{key} ({unit})",
           title=f"Trace of the {'position' if key == 'trPCov' else 'orientation'} covariance "
                 f"by interval (thesis fig. {'4.2' if key == 'trPCov' else '4.3'})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_orientation_rate_map(run: RunRecord, path: Path) -> Path | None:
    """Figure 4.4: keyframe positions coloured by ``d trOCov / dt`` (blue: converging)."""
    from matplotlib.colors import TwoSlopeNorm

    kf = [c for c in run.cycles if c.get("trOCov") is not None and c.get("x") is not None]
    if len(kf) < 3:
        return None
    a = np.asarray([(c["stamp"], c["x"], c["y"], c["trOCov"]) for c in kf], float)
    dt = np.diff(a[:, 0])
    ok = dt > 0
    rate = np.diff(a[:, 3])[ok] / dt[ok]
    xy = a[1:, 1:3][ok]
    if rate.size == 0:
        return None
    lim = float(np.percentile(np.abs(rate), 95)) or float(np.abs(rate).max()) or 1.0
    fig, (ax,) = _figure(height=6.0, width=7.5)
    every = np.asarray([(c["x"], c["y"]) for c in run.cycles if c.get("x") is not None], float)
    ax.plot(every[:, 0], every[:, 1], color="0.7", lw=0.8, zorder=1)
    sc = ax.scatter(xy[:, 0], xy[:, 1], c=np.clip(rate, -lim, lim), cmap="coolwarm", s=18,
                    norm=TwoSlopeNorm(vcenter=0.0, vmin=-lim, vmax=lim), zorder=2)
    fig.colorbar(sc, ax=ax, label="d trOCov / dt (rad²/s), clipped at the 95th percentile")
    ax.set_aspect("equal", adjustable="box")
    ax.set(xlabel="x, map frame (m)", ylabel="y (m)",
           title=f"Rate of trOCov along the path, {run.display} (thesis fig. 4.4)")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _policy_rows(run: RunRecord) -> np.ndarray:
    rows = [(p.get("stamp"), p.get("interval"), p.get("x")) for p in run.series.get("policy") or []]
    a = np.asarray([r for r in rows if finite(r[0]) is not None and finite(r[1]) is not None],
                   float).reshape(-1, 3)
    return a


def plot_intervals(runs: Sequence[RunRecord], t0: float, path: Path,
                   colors: dict[str, Any]) -> Path | None:
    """Figures 4.5 / 4.7: the interval each adaptive policy chose over bag time."""
    series = [(r, _policy_rows(r)) for r in runs if r.interval is None]
    series = [(r, a) for r, a in series if a.shape[0]]
    if not series:
        return None
    fig, axes = _figure(len(series), height=2.6)
    for ax, (r, a) in zip(axes, series, strict=True):
        t_end = max(a[-1, 0], max((c["stamp"] for c in r.cycles), default=a[-1, 0]))
        t = np.append(a[:, 0] - t0, t_end - t0)
        ax.step(t, np.append(a[:, 1], a[-1, 1]), where="post", color=colors[r.label], lw=1.2)
        # the policy's whole range, so that a policy stuck near one end shows as such
        top = max([float(a[:, 1].max())] + [float(r.params[k]) for k in POLICY_MAX_KEYS
                                             if finite(r.params.get(k)) is not None])
        ax.set_ylim(0.0, 1.08 * top)
        ax.set(ylabel="interval (s)", title=f"{r.label}: mapping interval over time")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("bag time (s)")
    fig.suptitle("Processing interval (thesis fig. 4.5 threshold, 4.7 adaptive)")
    return _save(fig, path)


def plot_sigmoid(run: RunRecord, path: Path) -> Path | None:
    """Figure 4.6: the adaptive policy's sigmoid with its effective parameters, and the
    (x, interval) points the run actually produced."""
    p = run.params
    keys = ("min_interval", "max_interval", "alpha", "beta")
    try:
        i_min, i_max, alpha, beta = (float(p[f"interval_policy.adaptive.{k}"]) for k in keys)
    except (KeyError, TypeError, ValueError):
        return None
    a = _policy_rows(run)
    observed = a[np.isfinite(a[:, 2])] if a.shape[0] else a
    lo, hi = -beta - 8.0 / alpha, -beta + 8.0 / alpha
    if observed.shape[0]:
        q = np.percentile(observed[:, 2], [1, 99])
        lo, hi = min(lo, q[0]), max(hi, q[1])
    x = np.linspace(lo, hi, 400)
    fig, (ax,) = _figure(width=7.0)
    ax.plot(x, sigmoid_interval(x, i_min, i_max, alpha, beta), "k-", lw=1.8,
            label=f"I = {i_min:g} + ({i_max:g} − {i_min:g}) / (1 + exp({alpha:g} (x + {beta:g})))")
    ax.axvline(-beta, color="0.5", ls=":", lw=1, label=f"x = −β = {-beta:g} (midpoint)")
    if observed.shape[0]:
        ax.scatter(observed[:, 2], observed[:, 1], s=10, alpha=0.5, color="tab:blue",
                   label=f"{run.label}: {observed.shape[0]} decisions of this run")
    ax.set_xlim(lo, hi)
    norm = p.get("interval_policy.adaptive.rate_normalization", "?")
    ax.set(xlabel=f"x = λP wP dtrPCov + λO wO dtrOCov (rate normalization: {norm})",
           ylabel="interval (s)", title="Adaptive interval function (thesis fig. 4.6)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_cpu(runs: Sequence[RunRecord], t0: float, path: Path, colors: dict[str, Any],
             bin_s: float = 5.0) -> Path | None:
    """Figure 4.8: mapping CPU demand over bag time (per-cycle CPU summed in ``bin_s`` bins, as
    a share of one core at real time: load independent), and the measured CPU % of
    map_optimization for real-time runs."""
    demand = []
    for r in runs:
        a = np.asarray([(c["stamp"], c["cpu_ms"]) for c in r.cycles
                        if c.get("stamp") is not None and c.get("cpu_ms") is not None], float)
        if a.shape[0]:
            demand.append((r, a))
    realtime = [r for r in runs if r.realtime and (r.series.get("resources") or {}).get("map_optimization")]
    if not demand and not realtime:
        return None
    fig, axes = _figure(1 + bool(realtime), height=3.6)
    if demand:
        ax = axes[0]
        t_end = max(a[-1, 0] for _, a in demand)
        edges = np.arange(t0, t_end + bin_s, bin_s)
        for r, a in demand:
            sums, _ = np.histogram(a[:, 0], bins=edges, weights=a[:, 1])
            ax.step(edges[:-1] - t0, 100.0 * sums / (1e3 * bin_s), where="post",
                    color=colors[r.label], lw=1.1, label=r.display)
        ax.set(xlabel="bag time (s)", ylabel="% of one core",
               title=f"Mapping CPU demand at real time (per-cycle CPU in {bin_s:g} s bins)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, ncol=2)
    if realtime:
        ax = axes[-1]
        for r in realtime:
            a = np.asarray(r.series["resources"]["map_optimization"], float)
            ax.plot(a[:, 0], a[:, 1], color=colors[r.label], lw=1.0, label=r.display)
        ax.set(xlabel="wall time since start (s)", ylabel="CPU %",
               title="map_optimization CPU % measured (real-time runs only)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, ncol=2)
    fig.suptitle("CPU by method (thesis fig. 4.8)")
    return _save(fig, path)


def plot_memory(runs: Sequence[RunRecord], path: Path, colors: dict[str, Any]) -> Path | None:
    """Figure 4.9: resident memory of map_optimization over the run."""
    fig, (ax,) = _figure()
    drawn = False
    for r in runs:
        samples = (r.series.get("resources") or {}).get("map_optimization")
        if samples:
            a = np.asarray(samples, float)
            ax.plot(a[:, 0], a[:, 2], color=colors[r.label], lw=1.1, label=r.display)
            drawn = True
    if not drawn:
        return None
    lossless = any(not r.realtime for r in runs)
    ax.set(xlabel="wall time since start (s)" + (" (lossless: not bag time)" if lossless else ""),
           ylabel="resident memory (MB)", title="map_optimization memory (thesis fig. 4.9)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    return _save(fig, path)


def plot_error(runs: Sequence[RunRecord], t0: float, path: Path, colors: dict[str, Any]) -> Path | None:
    """Figure 4.10: position error over bag time, vs ground truth and vs GPS."""
    kinds = [(k, title) for k, title in (("ate", "error vs ground truth (m)"),
                                         ("gps_error", "error vs GPS (m)"))
             if any(r.series.get(k) for r in runs)]
    if not kinds:
        return None
    fig, axes = _figure(len(kinds), height=3.4)
    for ax, (k, title) in zip(axes, kinds, strict=True):
        for r in runs:
            if r.series.get(k):
                a = np.asarray(r.series[k], float)
                ax.plot(a[:, 0] - t0, a[:, 1], color=colors[r.label], lw=1.1, label=r.display)
        ax.set(ylabel=title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, ncol=2)
    axes[-1].set_xlabel("bag time (s)")
    fig.suptitle("Position error by method, SE3-aligned (thesis fig. 4.10)")
    return _save(fig, path)


def _aligned_positions(run: RunRecord, gt: Trajectory | None) -> np.ndarray | None:
    traj = run.trajectory()
    if traj is None:
        return None
    try:
        if gt is not None:
            res = trajectory_errors(gt, traj).ate
            return traj.transformed(res.transform, res.scale).positions
        stamps, enu = RunFolder(run.path).read_gps_enu()
        if stamps.size >= 3:
            res = gps_error(traj, stamps, enu, align_method="se3")
            return traj.transformed(res.transform, res.scale).positions
    except MetricsError:
        pass
    return traj.positions


def plot_trajectories(runs: Sequence[RunRecord], gt: Trajectory | None, path: Path,
                      colors: dict[str, Any]) -> Path | None:
    """Figure 4.11: every method's path, aligned (SE3) onto the ground truth or the GPS."""
    fig, (ax,) = _figure(height=6.5, width=7.5)
    ref = None
    if gt is not None:
        ref = gt.positions
        ax.plot(ref[:, 0], ref[:, 1], color="0.6", lw=3.0, alpha=0.6, label="ground truth")
    else:
        for r in runs:
            stamps, enu = RunFolder(r.path).read_gps_enu()
            if stamps.size:
                ref = enu
                ax.scatter(enu[:, 0], enu[:, 1], s=6, color="0.5", label="GPS fixes")
                break
    drawn = False
    for r in runs:
        xyz = _aligned_positions(r, gt)
        if xyz is not None:
            ls = "--" if r.label.startswith("static") else "-"
            ax.plot(xyz[:, 0], xyz[:, 1], ls, color=colors[r.label], lw=1.1, label=r.display)
            drawn = True
            ref = xyz if ref is None else ref
    if not drawn:
        return None
    # a diverged run must not squash the others: keep the axes on the reference
    lo, hi = ref[:, :2].min(axis=0), ref[:, :2].max(axis=0)
    pad = 0.25 * max(float((hi - lo).max()), 1.0)
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.set(xlabel="east / x (m)", ylabel="north / y (m)",
           title="Paths of every method, SE3-aligned (thesis fig. 4.11)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    return _save(fig, path)


def error_key(rows: Sequence[dict]) -> tuple[str, str]:
    if present(rows, "ate_rmse_m"):
        return "ate_rmse_m", "ATE RMSE vs ground truth (m)"
    return "gps_rmse_m", "error vs GPS, RMSE (m)"
