"""Interval policy node: pose covariance (and mapping cycle cost or signals) in, mapping
interval out.

Subscribes ``lio_sam/mapping/pose_covariance`` (one PoseWithCovarianceStamped per keyframe,
ROS order), ``lio_sam/mapping/cycle_cost`` (Float64, CPU seconds per mapping cycle, for
the budget policy) and, for the innovation policy, ``lio_sam/mapping/cycle_signals`` (the
correction registration applied to the IMU prediction, every cycle); publishes
``lio_sam/interval_policy/interval`` (Float64, s, latched) after every update and once at start,
and ``lio_sam/interval_policy/diagnostics`` with every input and intermediate value. The node
never touches the pose graph; the mapping gate applies the latest interval.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node
from std_msgs.msg import Float64

from .. import topics
from ..config import ConfigError
from ..conversions import diagnostic_array_msg, msg_to_cycle_signals, msg_to_pose_covariance
from ..core.interval_policy import (
    IntervalDecision,
    IntervalPolicyError,
    make_interval_policy,
    pose_covariance_traces,
)
from .base import QOS_INTERNAL, QOS_LATCHED, declare_params, exit_process, run_node

__all__ = ["IntervalPolicyNode", "main"]


class IntervalPolicyNode(Node):
    """The configured policy behind topics; ``node_kwargs`` go to rclpy's Node (context,
    parameter_overrides) for in-process use."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("interval_policy", **node_kwargs)
        params = declare_params(self)
        try:
            self.policy = make_interval_policy(params)
        except IntervalPolicyError as exc:
            # config.validate rejects these first; this keeps run_node's clean exit if not
            raise ConfigError(str(exc)) from None
        self.n_updates = 0
        self.n_rejected = 0
        self._last_stamp_ns = 0
        self._interval_pub = self.create_publisher(Float64, topics.POLICY_INTERVAL, QOS_LATCHED)
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.POLICY_DIAGNOSTICS,
                                               QOS_INTERNAL)
        self.create_subscription(PoseWithCovarianceStamped, topics.MAPPING_POSE_COVARIANCE,
                                 self._on_covariance, QOS_INTERNAL)
        self.create_subscription(Float64, topics.MAPPING_CYCLE_COST, self._on_cycle_cost,
                                 QOS_INTERNAL)
        if self.policy.answers_cycles:
            self.create_subscription(DiagnosticArray, topics.MAPPING_CYCLE_SIGNALS,
                                     self._on_cycle_signals, QOS_INTERNAL)
        self._publish(self.policy.initial_decision(), 0)
        self.get_logger().info(
            f"interval policy '{self.policy.name}', initial interval "
            f"{self.policy.initial_interval:.3f} s")

    def _on_covariance(self, msg: PoseWithCovarianceStamped) -> None:
        stamp_ns, _, covariance = msg_to_pose_covariance(msg)
        try:
            tr_p, tr_o = pose_covariance_traces(covariance)
            decision = self.policy.update(stamp_ns * 1e-9, tr_p, tr_o)
        except IntervalPolicyError as exc:
            self.n_rejected += 1
            self.get_logger().warning(f"pose covariance at {stamp_ns * 1e-9:.3f} s ignored: {exc}",
                                      throttle_duration_sec=5.0)
            return
        if decision.branch.endswith("ignored"):
            self.get_logger().warning(
                f"pose covariance at {decision.stamp:.3f} s is not after the previous one "
                f"(dt = {decision.dt:.3g} s): rates skipped, interval kept",
                throttle_duration_sec=5.0)
        self.n_updates += 1
        self._last_stamp_ns = stamp_ns
        self._publish(decision, stamp_ns)

    def _on_cycle_cost(self, msg: Float64) -> None:
        try:
            decision = self.policy.add_cycle_cost(msg.data)
        except IntervalPolicyError as exc:
            self.n_rejected += 1
            self.get_logger().warning(f"cycle cost ignored: {exc}", throttle_duration_sec=5.0)
            return
        if decision is None:
            return
        if decision.interval > self.policy.max_interval:
            self.get_logger().warning(
                f"mapping cycles cost {decision.extra['mean_cycle_cost']:.3f} CPU s on average: "
                f"a {decision.extra['cpu_share']:.0%} share needs {decision.interval:.2f} s "
                f"intervals, longer than the policy's {self.policy.max_interval:.2f} s; tracking "
                "may fail (in the thesis a static 2.2 s interval lost track)",
                throttle_duration_sec=10.0)
        self._publish(decision, self._last_stamp_ns)

    def _on_cycle_signals(self, msg: DiagnosticArray) -> None:
        try:
            signals = msg_to_cycle_signals(msg)
            decision = self.policy.add_cycle(signals)
        except (ValueError, IntervalPolicyError) as exc:
            self.n_rejected += 1
            self.get_logger().warning(f"cycle signals ignored: {exc}", throttle_duration_sec=5.0)
            return
        if decision is None:
            return
        self.n_updates += 1
        self._publish(decision, int(round(signals.stamp * 1e9)))

    def _publish(self, decision: IntervalDecision, stamp_ns: int) -> None:
        self._interval_pub.publish(Float64(data=float(decision.interval)))
        ignored = decision.branch.endswith("ignored")
        self._diag_pub.publish(diagnostic_array_msg(
            stamp_ns, self.get_name(), decision.branch, decision.key_values(),
            level=DiagnosticStatus.WARN if ignored else DiagnosticStatus.OK))


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``interval_policy``."""
    return run_node(IntervalPolicyNode, args, prog="interval_policy")


if __name__ == "__main__":
    exit_process(main())
