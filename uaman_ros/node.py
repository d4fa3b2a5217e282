"""The base of every uaman node: what run_nodes drives (done, drain, close) and the stream checks."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from rclpy.executors import Executor
from rclpy.node import Node

from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter

from uaman_ros.messages import Diagnostics, Rejections
from uaman_ros.ros_params import fixed_reason

__all__ = ['UamanNode']


class UamanNode(Node):
    """A node that ``run_nodes`` spins until it is ``done`` or stopped, then ``drain``s and ``close``s.

    Args:
        name: the node's name.
        param_docs: the parameter files' sections (ros_common.init), for nodes
            that keep or check them at start (the recorder); run_nodes passes them.

    Attributes:
        done: set True to end the spin (the plant at the end of its run).
        rejected: the counts of malformed and refused messages (uaman_ros.messages).
        param_docs: the parameter files' sections ({} when started without them).
        diagnostics: the node's /diagnostics status (set by the node), or None.
        standing_warning: what ``warn_once`` said ('' until then).
        exit_code: the process's exit code run_nodes returns (0; 1 for a node that gave up,
            such as a plant whose controller never came).
        DELIVERS: whether run_nodes waits at exit until every reliable reader
            acknowledged what this node published (its samples reach the recorder).
    """

    DELIVERS = True

    def __init__(self, name: str, *, param_docs: Mapping[str, Any] | None = None, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.done = False
        self.exit_code = 0
        self.param_docs: Mapping[str, Any] = param_docs or {}
        self.rejected = Rejections(self)
        self.diagnostics: Diagnostics | None = None
        self.standing_warning = ''
        # use_sim_time and the like: never changed at run time (ros_params.FIXED; also for nodes
        # without a ParameterSet, the recorder)
        self.add_on_set_parameters_callback(self._refuse_fixed)

    def _refuse_fixed(self, params: list[Parameter]) -> SetParametersResult:
        """Refuse a run-time change of a FIXED parameter (use_sim_time) with its reason."""
        reason = fixed_reason(self, params)
        if reason:
            self.get_logger().warn(f'refused: {reason}')
        return SetParametersResult(successful=not reason, reason=reason)

    def warn_once(self, text: str) -> None:
        """Log ``text`` as a warning the first time only; it then stands (a WARN on /diagnostics)."""
        if self.standing_warning:
            return
        self.standing_warning = text
        self.get_logger().warn(text)
        if self.diagnostics is not None:
            self.diagnostics.publish()

    def drain(self, executor: Executor, stops: Sequence[int]) -> None:
        """Take what is still in flight after the spin ended (``stops``: the signals so far); nothing here."""

    def close(self) -> None:
        """Release what the node holds before it is destroyed (its final report); nothing here."""
