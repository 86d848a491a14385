"""Mapping-interval policies: how long map optimization waits between two mapping cycles.

The mapping gate runs a cycle when ``t_scan - t_last_cycle >= interval``. The policies here
choose ``interval`` from the pose marginal covariance that map optimization publishes after
every keyframe (thesis chapter 3):

- :class:`StaticIntervalPolicy`: LIO-SAM's fixed ``mappingProcessInterval`` (section 3.2);
- :class:`ThresholdIntervalPolicy`: two intervals switched by the sign of the covariance rates
  (eq. 3.6 / 4.2, in the meaning of the thesis' figures 4.4-4.5, see the README);
- :class:`AdaptiveIntervalPolicy`: a sigmoid of the weighted rates (eq. 3.19-3.21), with an
  optional normalization of the rates so that the sigmoid is exercised at all;
- :class:`BudgetIntervalPolicy`: any of the above, lengthened so that mapping cycles use at
  most a share of one core.

Inputs are the traces of the position and orientation blocks (``trPCov``, ``trOCov``) with
their bag-time stamps; :func:`pose_covariance_traces` takes them from a 6x6 covariance in ROS
order. Every update returns an :class:`IntervalDecision` carrying every intermediate value.
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ..config import IntervalPolicyParams, Params

__all__ = [
    "IntervalPolicyError",
    "IntervalDecision",
    "CovarianceRates",
    "CovarianceRateTracker",
    "RunningScale",
    "IntervalPolicy",
    "StaticIntervalPolicy",
    "ThresholdIntervalPolicy",
    "AdaptiveIntervalPolicy",
    "BudgetIntervalPolicy",
    "CycleSignals",
    "pose_covariance_traces",
    "sigmoid_interval",
    "make_interval_policy",
    "make_interval_policy_from_section",
    "check_policy_section",
    "POLICY_TYPES",
    "RATE_NORMALIZATIONS",
]

NAN = float("nan")
POLICY_TYPES = ("static", "threshold", "adaptive", "budget", "innovation")
RATE_NORMALIZATIONS = ("none", "running_scale")


class IntervalPolicyError(ValueError):
    """Invalid policy argument or input; the message says which and what to do."""


# --------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------
def pose_covariance_traces(covariance_ros: np.ndarray) -> tuple[float, float]:
    """``(trPCov, trOCov)`` of a 6x6 pose covariance in ROS order (x, y, z, roll, pitch, yaw),
    given as (6, 6) or the 36 row-major values of a ROS message.

    GTSAM's Pose3 marginals are in (rotation, translation) order: reorder them before (the
    ROS message already is).
    """
    cov = np.asarray(covariance_ros, dtype=float)
    if cov.size != 36:
        raise IntervalPolicyError(
            f"pose covariance has {cov.size} values: expected 36 (6x6, x y z roll pitch yaw)")
    cov = cov.reshape(6, 6)
    if not np.isfinite(cov).all():
        raise IntervalPolicyError("pose covariance contains NaN or infinity")
    diag = np.diag(cov)
    if (diag < 0).any():
        raise IntervalPolicyError(
            f"pose covariance has negative variances on its diagonal ({diag.min():.3g})")
    return float(diag[:3].sum()), float(diag[3:].sum())


@dataclass(frozen=True)
class CovarianceRates:
    """One covariance update with the rates of change since the previous one (eq. 3.7).

    ``status`` is ``"first"`` (no previous update: rates are NaN), ``"ok"``, or
    ``"ignored"`` (stamp not after the previous one: rates are NaN, state unchanged).
    """

    stamp: float
    tr_p: float
    tr_o: float
    dt: float = NAN
    rate_p: float = NAN
    rate_o: float = NAN
    status: str = "ok"


class CovarianceRateTracker:
    """Rates of trPCov and trOCov per second between consecutive updates (thesis eq. 3.7)."""

    def __init__(self) -> None:
        self._last: tuple[float, float, float] | None = None

    def update(self, stamp: float, tr_p: float, tr_o: float) -> CovarianceRates:
        """Rates since the previous accepted update. A stamp that is not later than the
        previous one (duplicate or reordered message) is ignored: dividing by ``dt <= 0``
        would give an infinite or sign-flipped rate."""
        values = (float(stamp), float(tr_p), float(tr_o))
        if not all(math.isfinite(v) for v in values):
            raise IntervalPolicyError(
                f"covariance update with non-finite values (stamp={stamp}, trPCov={tr_p}, "
                f"trOCov={tr_o}): skip it")
        stamp, tr_p, tr_o = values
        if self._last is None:
            self._last = values
            return CovarianceRates(stamp, tr_p, tr_o, status="first")
        t0, p0, o0 = self._last
        dt = stamp - t0
        if dt <= 0.0:
            return CovarianceRates(stamp, tr_p, tr_o, dt=dt, status="ignored")
        self._last = values
        return CovarianceRates(stamp, tr_p, tr_o, dt=dt, rate_p=(tr_p - p0) / dt,
                               rate_o=(tr_o - o0) / dt)


class RunningScale:
    """Typical magnitude of a rate: the median of its absolute value over the last ``window``
    updates (the current one included).

    The median, not the RMS: a loop closure drops trOCov in one update by 50-500 typical
    growth steps; in an RMS that one value would shrink every later normalized rate for a
    whole window, and the interval would stay long while the robot explores. ``floor`` (rate
    units) stops numerical noise of a constant covariance from being blown up to +-1.
    """

    def __init__(self, window: int) -> None:
        if window < 1:
            raise IntervalPolicyError(f"running scale window = {window}: must be >= 1")
        self._abs = deque(maxlen=int(window))

    def __len__(self) -> int:
        return len(self._abs)

    def normalize(self, rate: float, floor: float) -> tuple[float, float]:
        """Add ``rate`` to the window; return ``(rate / scale, scale)``."""
        self._abs.append(abs(rate))
        scale = max(float(np.median(np.fromiter(self._abs, float, len(self._abs)))), floor,
                    np.finfo(float).tiny)
        return rate / scale, scale


@dataclass(frozen=True)
class CycleSignals:
    """What one mapping cycle tells about the prediction it started from.

    ``translation`` / ``rotation``: the size of the correction that scan-to-map registration
    applied to the initial guess (m, rad: ``|log(guess^-1 pose)|``), i.e. the error of the
    IMU prediction over ``dt``, the sensor time since the previous mapping cycle (NaN for the
    first). ``predicted``: the guess came from IMU odometry (otherwise the correction says
    nothing about the IMU). ``matched``: registration converged on enough correspondences;
    ``degenerate``: some direction kept the prediction (its error is invisible in the
    correction).
    """

    stamp: float
    dt: float
    translation: float
    rotation: float
    predicted: bool = True
    matched: bool = True
    degenerate: bool = False


# --------------------------------------------------------------------------------------------
# Decisions
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class IntervalDecision:
    """The interval chosen after one update, and everything it was computed from.

    ``branch`` names the case taken: ``initial``, ``first`` (no rate yet), ``ignored``
    (stamp not after the previous one: the previous interval is kept), ``fixed`` (static),
    ``long`` / ``short`` (threshold), ``sigmoid`` (adaptive), ``budget`` (the cost cap set the
    interval). Undefined values are NaN.
    """

    interval: float
    policy: str
    branch: str
    stamp: float = NAN
    tr_p: float = NAN
    tr_o: float = NAN
    dt: float = NAN
    rate_p: float = NAN
    rate_o: float = NAN
    x: float = NAN
    extra: dict[str, float] = field(default_factory=dict)

    def key_values(self) -> list[tuple[str, str]]:
        """Every value as ``(key, text)`` pairs, for a diagnostics message."""
        def fmt(v: float) -> str:
            return format(v, ".9g")

        # traces in full precision: with LIO-SAM's 1e8 translation prior trPCov is ~3e8 and
        # changes in its 10th digit, which plots of the trace (thesis fig. 4.2) need
        out = [("policy", self.policy), ("branch", self.branch), ("interval", fmt(self.interval)),
               ("stamp", format(self.stamp, ".9f")), ("trPCov", format(self.tr_p, ".17g")),
               ("trOCov", format(self.tr_o, ".17g")), ("dt", fmt(self.dt)), ("dtrPCov", fmt(self.rate_p)),
               ("dtrOCov", fmt(self.rate_o)), ("x", fmt(self.x))]
        out += [(k, fmt(v)) for k, v in self.extra.items()]
        return out


# --------------------------------------------------------------------------------------------
# Policies
# --------------------------------------------------------------------------------------------
def _check_interval(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise IntervalPolicyError(f"{name} = {value}: must be finite")
    if not value > 0.0:
        raise IntervalPolicyError(f"{name} = {value}: must be a positive number of seconds (> 0)")
    return value


def _check_interval_range(lo_name: str, lo: float, hi_name: str, hi: float) -> tuple[float, float]:
    """Two positive intervals, the first not longer than the second."""
    lo_value, hi_value = _check_interval(lo_name, lo), _check_interval(hi_name, hi)
    if lo_value > hi_value:
        raise IntervalPolicyError(
            f"{lo_name} = {lo} > {hi_name} = {hi}: the intervals are inverted")
    return lo_value, hi_value


def _check_finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise IntervalPolicyError(f"{name} = {value}: must be finite")
    return value


class IntervalPolicy(ABC):
    """Interval from covariance updates. Subclasses implement :meth:`_decide`."""

    name: str = "policy"

    def __init__(self) -> None:
        self._rates = CovarianceRateTracker()
        self._last: IntervalDecision | None = None

    @property
    @abstractmethod
    def initial_interval(self) -> float:
        """Interval the mapping gate uses before the first decision."""

    @property
    @abstractmethod
    def max_interval(self) -> float:
        """Longest interval the policy itself can ask for."""

    @property
    def last_decision(self) -> IntervalDecision:
        """The latest decision (the initial one before any update)."""
        return self._last if self._last is not None else self.initial_decision()

    def initial_decision(self) -> IntervalDecision:
        return IntervalDecision(self.initial_interval, self.name, "initial")

    def update(self, stamp: float, tr_p: float, tr_o: float) -> IntervalDecision:
        """Decide the interval after a covariance update at ``stamp`` (s, bag time)."""
        rates = self._rates.update(stamp, tr_p, tr_o)
        if rates.status == "ok":
            decision = self._decide(rates)
        else:
            decision = IntervalDecision(self.last_decision.interval, self.name, rates.status,
                                        rates.stamp, rates.tr_p, rates.tr_o, rates.dt)
        self._last = decision
        return decision

    def add_cycle_cost(self, cpu_seconds: float) -> IntervalDecision | None:
        """CPU seconds of one mapping cycle; only the budget policy uses it (returns None
        otherwise)."""
        return None

    def add_cycle(self, signals: CycleSignals) -> IntervalDecision | None:
        """The prediction error of one mapping cycle; only the innovation policy uses it
        (returns None otherwise)."""
        return None

    @property
    def answers_cycles(self) -> bool:
        """True when the policy answers every mapping cycle (not only keyframes): the gate
        then waits for that answer before it reports the scan done in lossless replay."""
        return False

    @abstractmethod
    def _decide(self, rates: CovarianceRates) -> IntervalDecision: ...

    def _decision(self, interval: float, branch: str, rates: CovarianceRates, *,
                  x: float = NAN, extra: dict[str, float] | None = None) -> IntervalDecision:
        return IntervalDecision(interval, self.name, branch, rates.stamp, rates.tr_p, rates.tr_o,
                                rates.dt, rates.rate_p, rates.rate_o, x, extra or {})


class StaticIntervalPolicy(IntervalPolicy):
    """A fixed interval (LIO-SAM's ``mappingProcessInterval``); rates are still reported."""

    name = "static"

    def __init__(self, interval: float) -> None:
        super().__init__()
        self.interval = _check_interval("mappingProcessInterval", interval)

    @property
    def initial_interval(self) -> float:
        return self.interval

    @property
    def max_interval(self) -> float:
        return self.interval

    def _decide(self, rates: CovarianceRates) -> IntervalDecision:
        return self._decision(self.interval, "fixed", rates)


class ThresholdIntervalPolicy(IntervalPolicy):
    """``long_interval`` where the uncertainty shrinks or holds, ``short_interval`` where it
    grows (the thesis' figures 4.4-4.5; its eq. 4.2 has the branches the other way round).

    ``combine="or"``: long when ``rate_p <= p1 or rate_o <= p2`` (eq. 3.6's condition);
    ``combine="and"``: long only when both rates are at or below their thresholds.
    """

    name = "threshold"

    def __init__(self, short_interval: float, long_interval: float, p1: float = 0.0,
                 p2: float = 0.0, combine: str = "or") -> None:
        super().__init__()
        self.short_interval, self.long_interval = _check_interval_range(
            "short_interval", short_interval, "long_interval", long_interval)
        if combine not in ("or", "and"):
            raise IntervalPolicyError(f"combine = {combine!r}: must be 'or' or 'and'")
        self.p1, self.p2 = _check_finite("p1", p1), _check_finite("p2", p2)
        self.combine = combine

    @property
    def initial_interval(self) -> float:
        return self.short_interval

    @property
    def max_interval(self) -> float:
        return self.long_interval

    def _decide(self, rates: CovarianceRates) -> IntervalDecision:
        p_settled = rates.rate_p <= self.p1
        o_settled = rates.rate_o <= self.p2
        settled = (p_settled or o_settled) if self.combine == "or" else (p_settled and o_settled)
        if settled:
            return self._decision(self.long_interval, "long", rates)
        return self._decision(self.short_interval, "short", rates)


def sigmoid_interval(x: float | np.ndarray, min_interval: float, max_interval: float,
                     alpha: float, beta: float) -> float | np.ndarray:
    """Thesis eq. 3.20: ``I_min + (I_max - I_min) / (1 + exp(alpha * (x + beta)))``.

    ``x -> +inf`` gives ``I_min``, ``x -> -inf`` gives ``I_max``, ``x = -beta`` the midpoint.
    """
    # 1 / (1 + exp(u)) as exp(-log(1 + exp(u))): no overflow for large u (and no scipy import,
    # 0.5-1 s of CPU at the start of every node that loads the policies)
    u = alpha * (np.asarray(x, dtype=float) + beta)
    return min_interval + (max_interval - min_interval) * np.exp(-np.logaddexp(0.0, u))


class AdaptiveIntervalPolicy(IntervalPolicy):
    """Thesis eq. 3.19-3.21: ``x = lambda_p w_p dtrPCov + lambda_o w_o dtrOCov`` and the
    sigmoid :func:`sigmoid_interval` of ``x``.

    ``normalization="running_scale"`` divides each rate by its :class:`RunningScale` first, so
    that ``x`` counts typical rates (raw rates are 1e-6..1e2 and would leave the sigmoid at
    its ``x = 0`` value, about 0.69 s); ``floor`` is relative: a rate below ``floor * trace``
    per second counts as numerical noise. ``"none"`` uses the raw rates (thesis).
    """

    name = "adaptive"

    def __init__(self, min_interval: float, max_interval: float, alpha: float = 0.4,
                 beta: float = 2.0, lambda_p: float = 1.0, lambda_o: float = 1.0,
                 w_p: float = 0.5, w_o: float = 0.5, *, normalization: str = "running_scale",
                 window: int = 50, floor: float = 1e-12) -> None:
        super().__init__()
        self.min_interval, self._max_interval = _check_interval_range(
            "min_interval", min_interval, "max_interval", max_interval)
        if not (_check_finite("alpha", alpha) > 0):
            raise IntervalPolicyError(
                f"alpha = {alpha}: must be > 0 (a negative alpha inverts the sigmoid: growing "
                "uncertainty would lengthen the interval)")
        _check_finite("beta", beta)
        for key, v in (("lambda_p", lambda_p), ("lambda_o", lambda_o), ("w_p", w_p), ("w_o", w_o)):
            if not (_check_finite(key, v) >= 0):
                raise IntervalPolicyError(f"{key} = {v}: must be a finite number >= 0")
        if abs(w_p + w_o - 1.0) > 1e-6:
            raise IntervalPolicyError(
                f"w_p + w_o = {w_p + w_o:.6g}: the weights must sum to 1 (eq. 3.21)")
        if normalization not in RATE_NORMALIZATIONS:
            raise IntervalPolicyError(
                f"rate_normalization = {normalization!r}: use one of "
                f"{', '.join(RATE_NORMALIZATIONS)}")
        if not (_check_finite("normalization_floor", floor) >= 0):
            raise IntervalPolicyError(
                f"normalization_floor = {floor}: must be a finite number >= 0")
        # A median over one value normalizes every rate to +-1: the interval would only ever
        # take two values, which is the threshold policy, not a sigmoid of a typical rate.
        if int(window) != window or window < 2:
            raise IntervalPolicyError(
                f"normalization_window = {window}: must be a whole number >= 2")
        self.alpha, self.beta = float(alpha), float(beta)
        self.lambda_p, self.lambda_o = float(lambda_p), float(lambda_o)
        self.w_p, self.w_o = float(w_p), float(w_o)
        self.normalization = normalization
        self.floor = float(floor)
        self._scale_p = RunningScale(window)
        self._scale_o = RunningScale(window)

    @property
    def initial_interval(self) -> float:
        return self.min_interval

    @property
    def max_interval(self) -> float:
        return self._max_interval

    def _decide(self, rates: CovarianceRates) -> IntervalDecision:
        extra: dict[str, float] = {}
        z_p, z_o = rates.rate_p, rates.rate_o
        if self.normalization == "running_scale":
            z_p, scale_p = self._scale_p.normalize(rates.rate_p, self.floor * abs(rates.tr_p))
            z_o, scale_o = self._scale_o.normalize(rates.rate_o, self.floor * abs(rates.tr_o))
            extra = {"z_p": z_p, "z_o": z_o, "scale_p": scale_p, "scale_o": scale_o}
        x = self.lambda_p * self.w_p * z_p + self.lambda_o * self.w_o * z_o
        interval = float(sigmoid_interval(x, self.min_interval, self._max_interval,
                                          self.alpha, self.beta))
        return self._decision(interval, "sigmoid", rates, x=x, extra=extra)


class BudgetIntervalPolicy(IntervalPolicy):
    """Another policy's interval, lengthened so that mapping uses at most ``cpu_share`` of one
    core: ``interval = max(wrapped, mean cycle cost over the last window / cpu_share)``.

    The share is of one core per second of sensor time (wall time at real-time playback).
    """

    name = "budget"

    def __init__(self, wrapped: IntervalPolicy, cpu_share: float = 0.3, window: int = 20) -> None:
        super().__init__()
        if isinstance(wrapped, BudgetIntervalPolicy):
            raise IntervalPolicyError(
                "wrapped = 'budget': the budget policy cannot wrap another budget policy")
        if not (0.0 < cpu_share <= 1.0):
            raise IntervalPolicyError(f"cpu_share = {cpu_share}: must be in (0, 1]")
        if int(window) != window or window < 1:
            raise IntervalPolicyError(f"window = {window}: must be a whole number >= 1 cycle")
        self.wrapped = wrapped
        self.cpu_share = float(cpu_share)
        self._costs: deque[float] = deque(maxlen=int(window))

    @property
    def initial_interval(self) -> float:
        return self.wrapped.initial_interval

    @property
    def max_interval(self) -> float:
        return self.wrapped.max_interval

    @property
    def cost_interval(self) -> float:
        """Shortest interval the measured cycle cost allows (0 before any cost)."""
        if not self._costs:
            return 0.0
        return float(np.mean(np.fromiter(self._costs, float, len(self._costs)))) / self.cpu_share

    def update(self, stamp: float, tr_p: float, tr_o: float) -> IntervalDecision:
        self._last = self._clamp(self.wrapped.update(stamp, tr_p, tr_o))
        return self._last

    def add_cycle_cost(self, cpu_seconds: float) -> IntervalDecision:
        """Record the CPU seconds of one mapping cycle and re-decide."""
        cpu_seconds = float(cpu_seconds)
        if not (cpu_seconds >= 0.0 and math.isfinite(cpu_seconds)):
            raise IntervalPolicyError(
                f"mapping cycle cost = {cpu_seconds} s: must be a finite number >= 0")
        self._costs.append(cpu_seconds)
        self._last = self._clamp(self.wrapped.last_decision)
        return self._last

    def _decide(self, rates: CovarianceRates) -> IntervalDecision:  # pragma: no cover
        raise NotImplementedError("BudgetIntervalPolicy.update delegates to the wrapped policy")

    def _clamp(self, inner: IntervalDecision) -> IntervalDecision:
        cost_interval = self.cost_interval
        capped = cost_interval > inner.interval
        extra = dict(inner.extra)
        extra.update(wrapped_interval=inner.interval, cost_interval=cost_interval,
                     mean_cycle_cost=cost_interval * self.cpu_share, cpu_share=self.cpu_share,
                     cycles_in_window=float(len(self._costs)))
        return IntervalDecision(
            max(inner.interval, cost_interval), self.name,
            "budget" if capped else f"{inner.policy}:{inner.branch}",
            inner.stamp, inner.tr_p, inner.tr_o, inner.dt, inner.rate_p, inner.rate_o, inner.x,
            extra)


# --------------------------------------------------------------------------------------------
# Factory
# --------------------------------------------------------------------------------------------
def _build_policy(section: IntervalPolicyParams, kind: str,
                  static_interval: float = 0.1) -> IntervalPolicy:
    """The policy of one kind from its config section; constructor errors name the parameter
    by its config name (without the ``interval_policy.<kind>.`` prefix)."""
    if kind == "static":
        return StaticIntervalPolicy(static_interval)
    if kind == "threshold":
        t = section.threshold
        return ThresholdIntervalPolicy(t.short_interval, t.long_interval, t.p1, t.p2, t.combine)
    if kind == "adaptive":
        a = section.adaptive
        return AdaptiveIntervalPolicy(
            a.min_interval, a.max_interval, a.alpha, a.beta, a.lambda_p, a.lambda_o,
            a.w_p, a.w_o, normalization=a.rate_normalization,
            window=a.normalization_window, floor=a.normalization_floor)
    if kind == "innovation":
        from .innovation_policy import InnovationIntervalPolicy

        n = section.innovation
        return InnovationIntervalPolicy(
            n.min_interval, n.max_interval, translation_tolerance=n.translation_tolerance,
            rotation_tolerance=n.rotation_tolerance, translation_floor=n.translation_floor,
            rotation_floor=n.rotation_floor, order=n.order, growth=n.growth, release=n.release)
    if kind == "budget":
        b = section.budget
        if b.wrapped not in ("static", "threshold", "adaptive"):
            raise IntervalPolicyError(
                f"wrapped = {b.wrapped!r}: must be static, threshold or adaptive")
        return BudgetIntervalPolicy(_build_policy(section, b.wrapped, static_interval),
                                    b.cpu_share, b.window)
    raise IntervalPolicyError(
        f"type = {kind!r}: unknown policy, use one of {', '.join(POLICY_TYPES)}")


def check_policy_section(section: IntervalPolicyParams, kind: str) -> None:
    """Raise :class:`IntervalPolicyError` when the ``kind`` part of ``section`` is invalid
    (the configuration's validation asks this, so the rules live only in the constructors).
    A budget section is checked around a threshold policy, so that only its own values count."""
    if kind == "budget":
        b = section.budget
        if b.wrapped not in ("static", "threshold", "adaptive"):
            raise IntervalPolicyError(
                f"wrapped = {b.wrapped!r}: must be static, threshold or adaptive")
        BudgetIntervalPolicy(StaticIntervalPolicy(1.0), b.cpu_share, b.window)
        return
    _build_policy(section, kind)


def make_interval_policy_from_section(section: IntervalPolicyParams,
                                      static_interval: float) -> IntervalPolicy:
    """The policy of a config section (``Params.interval_policy``); ``static_interval`` is
    LIO-SAM's ``mappingProcessInterval``."""
    return _build_policy(section, section.type, static_interval)


def make_interval_policy(params: Params) -> IntervalPolicy:
    """The policy selected by ``params.interval_policy.type``."""
    return make_interval_policy_from_section(params.interval_policy, params.mappingProcessInterval)
