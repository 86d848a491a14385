"""GPS fixes for the pose graph: NavSatFix -> local ENU, and LIO-SAM's rules for when a GPS
factor is added.

LIO-SAM takes GPS as odometry from robot_localization's navsat_transform; here the fixes are
converted directly. The ENU datum is the first valid fix, taken as the map origin (the lidar's
start position), as navsat_transform does with its first fix. LIO-SAM's rules (addGPSFactor):
no factor before the robot moved 5 m from the first keyframe, none while the pose variance is
below ``poseCovThreshold``, only fixes within 0.2 s of the scan, fixes whose horizontal variance
exceeds ``gpsCovThreshold`` ignored, at least 5 m between used fixes, the altitude replaced by
the current estimate unless ``useGpsElevation``, variances floored at 1 m^2.

Why those rules leave the graph without GPS (README "Map optimization"): the 0.2 s window
never matches when the mapped scans fall between fixes (at a 2.0 s interval every keyframe can
sit 0.5 s from the nearest 1 Hz fix), and the covariance rule stops GPS for good once the first
factors anchored the graph: with LIO-SAM's 1e-6 odometry variances the marginal never grows
back to 25 m^2, however far the odometry drifts. ``gate="innovation"`` (the default) replaces
both: the fix nearest the keyframe within half a GPS period, moved along the keyframe velocity
to the keyframe stamp, is accepted when its innovation against the predicted position passes a
chi-square test

    r = p_fix - (p_kf + v dt),   S = P_kf + R_fix + (drift_rate d)^2 I + (sigma_v dt)^2 I,
    accept when r^T S^-1 r <= chi2_gate (2 dof: east, north; 3 with useGpsElevation)

where ``P_kf`` is the pose marginal's position block (world frame), ``d`` the distance travelled
since the last accepted fix (the odometry drifts more than its covariance says: ``drift_rate``
per metre), so that multipath jumps are refused and good fixes are used however small the
marginal. Fixes that keep disagreeing for ``lost_after`` seconds may mean that the track, not
GPS, is wrong, but only if they agree with each other: a drifted or jumped track leaves every fix
off by the same offset, multipath leaves them scattered (a reflection per burst, in any
direction). So the residuals ``r`` of the fixes refused in the last ``lost_after`` seconds are
compared with their median, each in its own noise (``R_fix``, floored at 1 m^2): a fix agrees
when ``(r - median)^T R^-1 (r - median) <= chi2_gate``. When at least ``reanchor_agreement`` of
them (and at least 3) agree, the refusals are a consistent offset: once they have lasted
``lost_after`` s, a fix that agrees re-anchors the track, placed at the track plus the median of
the agreeing residuals (not at that one fix). Otherwise they are scattered: refused with reason
``multipath``, never re-anchored, and not evidence of a lost track (``core.divergence``). Before
any factor (datum at the map start) the only reference is the datum fix itself, a single fix
never judged: when the first ``DATUM_SHIFT_FIXES`` refused fixes agree on one offset, that fix was
multipath, and the datum is moved by the offset (``datum_shift``) instead of re-anchoring the
track. Every decision is kept as divergence evidence (``decisions``).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from .geodesy import LocalENU
from .sensors import GpsFix

__all__ = ["GpsFactorSource", "GpsMeasurement", "GpsDecision", "gps_source_from_params"]


@dataclass
class GpsMeasurement:
    t: float
    enu: np.ndarray        # (3,) metres in the datum's ENU frame
    variances: np.ndarray  # (3,) m^2, east, north, up


# rad: the map frame's yaw against ENU before GPS fixes it (LIO-SAM's prior on the first pose's
# rotation, variance 1e-2 rad^2)
MAP_YAW_SIGMA = 0.1
CHI2_99_2DOF = 9.21
CHI2_99_3DOF = 11.34
MIN_CONSENSUS_FIXES = 3  # refused fixes needed before they can be called consistent or scattered
DATUM_SHIFT_FIXES = 5    # refused fixes agreeing on one offset before any factor: the datum is off


@dataclass
class GpsDecision:
    """What happened to one fix considered for a keyframe."""

    t: float               # fix stamp
    stamp: float           # keyframe stamp
    innovation: np.ndarray  # (3,) m, fix minus predicted position (z 0 without elevation)
    chi2: float
    accepted: bool
    # accepted | reanchor | innovation (refused; the refusals agree with each other, or are too few
    # to tell) | multipath (refused; the refusals are scattered) | datum_shift (refused; the datum
    # was moved by the offset the refusals agree on) | fix_variance | spacing | datum
    reason: str


class GpsFactorSource:
    def __init__(self, *, gps_cov_threshold: float, pose_cov_threshold: float,
                 use_elevation: bool, min_travel: float = 5.0, min_spacing: float = 5.0,
                 max_time_offset: float = 0.2, max_queue: int = 1000, gate: str = "lio_sam",
                 chi2_gate: float | None = None, drift_rate: float = 0.02,
                 velocity_sigma: float = 0.3, lost_after: float = 15.0,
                 reanchor_agreement: float = 0.7) -> None:
        if gate not in ("lio_sam", "innovation"):
            raise ValueError(f"gps gate {gate!r}: use 'lio_sam' or 'innovation'")
        self.gps_cov_threshold = gps_cov_threshold
        self.pose_cov_threshold = pose_cov_threshold
        self.use_elevation = use_elevation
        self.min_travel = min_travel
        self.min_spacing = min_spacing
        self.max_time_offset = max_time_offset
        self.gate = gate
        self.chi2_gate = chi2_gate if chi2_gate is not None else (
            CHI2_99_3DOF if use_elevation else CHI2_99_2DOF)
        self.drift_rate = drift_rate
        self.velocity_sigma = velocity_sigma
        self.lost_after = lost_after
        self.reanchor_agreement = reanchor_agreement
        # (t, residual, noise variances) of the fixes refused in the last lost_after seconds
        self._refused: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self.datum_shift = np.zeros(3)  # m, ENU: subtracted from every fix (innovation gate)
        self._queue: deque[GpsMeasurement] = deque(maxlen=max_queue)
        self._last_used: np.ndarray | None = None
        self._travel_since_used = 0.0
        self._last_position: np.ndarray | None = None
        self._first_position: np.ndarray | None = None
        # the datum fix was taken where the map starts (before the track moved 1 m): only then
        # does it say where the first fixes must be (see _datum_covariance)
        self._datum_at_start = False
        self._rejecting_since: float | None = None
        self.enu: LocalENU | None = None
        self.n_received = 0
        self.n_no_fix = 0     # status NO_FIX
        self.n_invalid = 0    # status FIX, but a position or variance that is not finite, or 0, 0
        self.n_used = 0
        self.n_rejected = 0
        self.n_reanchored = 0
        self.history: list[GpsMeasurement] = []  # every valid fix, for error-vs-GPS metrics
        self.decisions: list[GpsDecision] = []   # innovation gate: every fix it judged

    def add_fix(self, fix: GpsFix) -> GpsMeasurement | None:
        """Convert and queue a fix; returns the measurement, or None for a fix without position
        (counted in ``n_no_fix``) or with an unusable one (``n_invalid``): NaN or infinite
        latitude, longitude, altitude or variances, or exactly 0, 0 (what some receivers send
        before their first solution), which would otherwise become the map's datum."""
        self.n_received += 1
        if fix.status < 0:
            self.n_no_fix += 1
            return None
        values = np.array([fix.latitude, fix.longitude, fix.altitude], dtype=float)
        variances = np.diag(np.asarray(fix.covariance, dtype=float).reshape(3, 3))
        if (not np.isfinite(values).all() or not np.isfinite(variances).all()
                or (values[0] == 0.0 and values[1] == 0.0)):
            self.n_invalid += 1
            return None
        if self.enu is None:
            self.enu = LocalENU(fix.latitude, fix.longitude, fix.altitude)
            self._datum_at_start = (self._last_position is None or self._first_position is None
                                    or float(np.linalg.norm(self._last_position
                                                            - self._first_position)) < 1.0)
        enu = self.enu.to_enu(fix.latitude, fix.longitude, fix.altitude)
        cov = np.asarray(fix.covariance, dtype=float).reshape(3, 3)
        m = GpsMeasurement(t=fix.t, enu=np.asarray(enu, dtype=float), variances=np.diag(cov).copy())
        self._queue.append(m)
        self.history.append(m)
        return m

    def counts(self) -> dict[str, int]:
        """What became of the fixes received (for the run summary)."""
        return {"received": self.n_received, "no_fix": self.n_no_fix, "invalid": self.n_invalid,
                "valid": len(self.history), "used": self.n_used}

    def factor_for(self, stamp: float, *, first_keyframe_position: np.ndarray | None,
                   current_position: np.ndarray, pose_position_variances: np.ndarray,
                   position_covariance: np.ndarray | None = None,
                   velocity: np.ndarray | None = None) -> GpsMeasurement | None:
        """The GPS measurement to add as a factor for the keyframe at ``stamp``, or None.

        ``pose_position_variances`` are the x and y variances of the latest pose marginal
        (LIO-SAM compares poseCovariance(3,3) and (4,4) with poseCovThreshold);
        ``position_covariance`` (3x3, world frame) and ``velocity`` (m/s, world frame) are what
        the innovation gate needs (default: the variances on the diagonal, no motion).
        """
        current_position = np.asarray(current_position, dtype=float)
        if self._last_position is not None:
            self._travel_since_used += float(np.linalg.norm(current_position - self._last_position))
        self._last_position = current_position.copy()
        if self._first_position is None and first_keyframe_position is not None:
            self._first_position = np.asarray(first_keyframe_position, dtype=float).copy()
        if self.gate == "innovation":
            return self._innovation_factor(stamp, first_keyframe_position, current_position,
                                           pose_position_variances, position_covariance, velocity)
        if not self._queue or first_keyframe_position is None:
            return None
        if np.linalg.norm(current_position - first_keyframe_position) < self.min_travel:
            return None
        pv = np.asarray(pose_position_variances, dtype=float)
        if pv[0] < self.pose_cov_threshold and pv[1] < self.pose_cov_threshold:
            return None
        while self._queue:
            m = self._queue[0]
            if m.t < stamp - self.max_time_offset:
                self._queue.popleft()
                continue
            if m.t > stamp + self.max_time_offset:
                return None
            self._queue.popleft()
            if m.variances[0] > self.gps_cov_threshold or m.variances[1] > self.gps_cov_threshold:
                continue
            pos = m.enu.copy()
            var = m.variances.copy()
            if not self.use_elevation:
                pos[2] = current_position[2]
                var[2] = 0.01
            if abs(pos[0]) < 1e-6 and abs(pos[1]) < 1e-6:
                continue  # LIO-SAM skips the (0, 0) fix: the datum itself carries no information
            if self._last_used is not None and np.linalg.norm(pos - self._last_used) < self.min_spacing:
                continue
            self._last_used = pos
            self.n_used += 1
            return GpsMeasurement(t=m.t, enu=pos, variances=np.maximum(var, 1.0))
        return None

    # ------------------------------------------------------------------ innovation gate
    def _nearest_fix(self, stamp: float) -> GpsMeasurement | None:
        while self._queue and self._queue[0].t < stamp - self.max_time_offset:
            self._queue.popleft()
        best = None
        for m in self._queue:
            if m.t > stamp + self.max_time_offset:
                break
            if best is None or abs(m.t - stamp) < abs(best.t - stamp):
                best = m
        if best is not None:  # every fix is judged once: drop it and everything before it
            while self._queue and self._queue[0].t <= best.t:
                self._queue.popleft()
        return best

    def _datum_covariance(self, position: np.ndarray) -> np.ndarray:
        """Where the first fix may be, seen from the track, before any GPS factor.

        The graph's marginal is no help then: it is the gauge of LIO-SAM's 1e8 m^2 prior on the
        first pose, and against it any fix passes (a 5 m multipath fix 7 m into a park-rig run
        was accepted with chi2 0 and set the map's yaw, bending the whole track). What is
        known is that the map starts at the datum fix (the first valid one, taken at the first
        keyframe) with that fix's error, and that the map's yaw against ENU is uncertain by
        the first pose's prior (0.1 rad): so the datum fix's variance plus that yaw times the
        distance from the datum. The same holds for the second fix: one GPS factor fixes a
        point of the map but not its yaw (the prior's yaw variance is pi^2), so the marginal
        then let a multipath fix 18 m across the track pass (chi2 4.6 on a vehicle-urban bag
        at 0.1 s; it turned the map: ATE 6.6 cm); whichever of the two is tighter is used.
        A datum taken after the track moved (GPS came up late) says nothing of the sort: then
        the marginal decides, as before."""
        datum = np.maximum(self.history[0].variances, 1.0) if self.history else np.ones(3)
        lateral = (MAP_YAW_SIGMA * float(np.linalg.norm(np.asarray(position)[:2]))) ** 2
        return np.diag(datum) + np.diag([lateral, lateral, 0.0])

    def _innovation_factor(self, stamp: float, first_position: np.ndarray | None,
                           position: np.ndarray, pose_variances: np.ndarray,
                           position_covariance: np.ndarray | None,
                           velocity: np.ndarray | None) -> GpsMeasurement | None:
        if first_position is None:
            return None
        m = self._nearest_fix(stamp)
        if m is None:
            return None
        if np.linalg.norm(position - first_position) < self.min_travel:
            return None
        dt = m.t - stamp
        v = np.zeros(3) if velocity is None else np.asarray(velocity, dtype=float)
        predicted = position + v * dt
        if position_covariance is None:
            pv = np.asarray(pose_variances, dtype=float)
            position_covariance = np.diag([pv[0], pv[1], pv[0]])
        if self._datum_at_start and self.n_used < 2:
            datum = self._datum_covariance(position)
            # one factor fixes a point of the map, not its yaw: the marginal then still has the
            # gauge's free yaw (111 m^2 across the track 5 m on), and the datum bound is tighter
            if self.n_used == 0 or np.trace(datum[:2, :2]) < np.trace(position_covariance[:2, :2]):
                position_covariance = datum
        var = np.maximum(m.variances, 1.0)  # LIO-SAM's floor
        dims = 3 if self.use_elevation else 2
        enu = m.enu - self.datum_shift
        r = (enu - predicted)[:dims]
        inflation = (self.drift_rate * self._travel_since_used) ** 2 + (self.velocity_sigma * dt) ** 2
        cov = np.asarray(position_covariance, dtype=float)[:dims, :dims] + np.diag(var[:dims]) \
            + np.eye(dims) * inflation
        chi2 = float(r @ np.linalg.solve(cov, r))
        innovation = np.zeros(3)
        innovation[:dims] = r

        def decide(accepted: bool, reason: str) -> None:
            self.decisions.append(GpsDecision(t=m.t, stamp=stamp, innovation=innovation, chi2=chi2,
                                              accepted=accepted, reason=reason))

        if m.variances[0] > self.gps_cov_threshold or m.variances[1] > self.gps_cov_threshold:
            decide(False, "fix_variance")
            return None
        if abs(m.enu[0]) < 1e-6 and abs(m.enu[1]) < 1e-6:
            decide(False, "datum")
            return None
        pos = enu - v * dt  # the fix moved to the keyframe stamp
        if not self.use_elevation:
            pos[2] = position[2]
            var = var.copy()
            var[2] = 0.01
        var = var + (self.velocity_sigma * dt) ** 2 * np.array([1.0, 1.0, float(self.use_elevation)])
        reason = "accepted"
        if chi2 > self.chi2_gate:
            if self._rejecting_since is None:
                self._rejecting_since = m.t
            self._refused.append((m.t, r.copy(), var[:dims].copy()))
            while self._refused[0][0] < m.t - self.lost_after:
                self._refused.popleft()
            consensus = self._consensus()
            if (self.n_used == 0 and self._datum_at_start and consensus is not None and consensus[1]
                    and len(self._refused) >= DATUM_SHIFT_FIXES):
                # no factor yet, and the first fixes agree on one offset from the track: it is
                # the datum fix (a single fix, never judged) that is off, not the track
                self.datum_shift[:dims] += consensus[0]
                self._end_refusals()
                decide(False, "datum_shift")
                return None
            patient = m.t - self._rejecting_since < self.lost_after
            if patient or consensus is None or not consensus[1]:
                self.n_rejected += 1
                decide(False, "innovation" if consensus is not None or len(self._refused)
                       < MIN_CONSENSUS_FIXES else "multipath")
                return None
            # disagreeing for lost_after seconds by one offset: the track is what is wrong
            reason = "reanchor"
            pos[:dims] = position[:dims] + consensus[0]
            self.n_reanchored += 1
        if reason == "accepted" and self._last_used is not None \
                and np.linalg.norm(pos[:2] - self._last_used[:2]) < self.min_spacing:
            self._end_refusals()
            decide(False, "spacing")
            return None
        self._end_refusals()
        self._last_used = pos
        self._travel_since_used = 0.0
        self.n_used += 1
        decide(True, reason)
        return GpsMeasurement(t=m.t, enu=pos, variances=np.maximum(var, 1.0))  # LIO-SAM's floor

    def _end_refusals(self) -> None:
        self._rejecting_since = None
        self._refused.clear()

    def _consensus(self) -> tuple[np.ndarray, bool] | None:
        """Do the fixes refused in the last ``lost_after`` s agree on one offset from the track?

        None while they are scattered (fewer than ``reanchor_agreement`` of them, or fewer than
        ``MIN_CONSENSUS_FIXES``, within the chi-square gate of their median residual, each in its
        own noise); else the median residual of those that agree and whether the newest fix is
        one of them."""
        if len(self._refused) < MIN_CONSENSUS_FIXES:
            return None
        residuals = np.array([f[1] for f in self._refused])
        noise = np.array([f[2] for f in self._refused])
        median = np.median(residuals, axis=0)
        agree = np.sum((residuals - median) ** 2 / noise, axis=1) <= self.chi2_gate
        if agree.sum() < max(MIN_CONSENSUS_FIXES, self.reanchor_agreement * len(agree)):
            return None
        return np.median(residuals[agree], axis=0), bool(agree[-1])

    def stats(self) -> dict:
        """Counters for the run summary."""
        reasons: dict[str, int] = {}
        for d in self.decisions:
            reasons[d.reason] = reasons.get(d.reason, 0) + 1
        return {"gate": self.gate, "received": self.n_received, "no_fix": self.n_no_fix,
                "datum_shift_m": [round(float(x), 3) for x in self.datum_shift],
                "used": self.n_used, "rejected_innovation": self.n_rejected,  # incl. multipath
                "reanchored": self.n_reanchored, "decisions": reasons}


def gps_source_from_params(params) -> GpsFactorSource:
    innovation = params.gpsGate == "innovation"
    return GpsFactorSource(gps_cov_threshold=params.gpsCovThreshold,
                           pose_cov_threshold=params.poseCovThreshold,
                           use_elevation=params.useGpsElevation, gate=params.gpsGate,
                           max_time_offset=params.gpsMaxTimeOffset if innovation else 0.2,
                           chi2_gate=params.gpsGateChi2 if params.gpsGateChi2 > 0 else None,
                           drift_rate=params.gpsDriftRate, lost_after=params.gpsLostAfter,
                           reanchor_agreement=params.gpsReanchorAgreement)
