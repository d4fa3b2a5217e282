"""The base of every uaman node: what run_nodes drives (done, close) and the stream checks."""

from __future__ import annotations

from typing import Any

from rclpy.node import Node

from uaman_ros.messages import Rejections

__all__ = ['UamanNode']


class UamanNode(Node):
    """A node that ``run_nodes`` spins until it is ``done``, then ``close``s.

    Attributes:
        done: set True to end the spin (the plant at the end of its run).
        rejected: the counts of malformed and refused messages (uaman_ros.messages).
    """

    def __init__(self, name: str, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.done = False
        self.rejected = Rejections(self)

    def close(self) -> None:
        """Release what the node holds before it is destroyed (its final report); nothing here."""
