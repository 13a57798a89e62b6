"""The managed (lifecycle) variant of the localizer node, for nav2's lifecycle manager: same work as the plain node.

configure loads the map and builds the localizer (re-reading the parameters, so map_path may change between
cleanup and configure), activate starts the subscriptions, the relocalize service and the timers, deactivate stops
them (no pose is published while inactive), cleanup releases the map, localizer and publishers. rclpy has no bond
library: set `bond_timeout: 0.0` for this node's lifecycle manager.
"""
from __future__ import annotations

import sys
from typing import Any

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from .node import LocalizerRuntime, MapError, run
from .params import NODE_NAME


class LifecycleLocalizerNode(LocalizerRuntime, LifecycleNode):
    """Lifecycle node around the shared LocalizerRuntime; publishers are lifecycle publishers."""

    def __init__(self, **node_kwargs: Any) -> None:
        """Declare the parameters (ParamError on bad values or typos); unconfigured until configure."""
        LifecycleNode.__init__(self, NODE_NAME, **node_kwargs)
        self.settings = self._declare()
        self.localizer = None
        self.configured = False
        self._io: list[Any] = []
        self._cloud_sub: Any = None

    def _make_publisher(self, msg_type: Any, topic: str, qos: Any) -> Any:
        """A lifecycle publisher: it publishes only while the node is active."""
        return self.create_lifecycle_publisher(msg_type, topic, qos)

    def _destroy_publisher(self, pub: Any) -> None:
        """Destroy a lifecycle publisher."""
        self.destroy_lifecycle_publisher(pub)

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Read the parameters, load the map, build the localizer; FAILURE (stays unconfigured) when that fails."""
        try:
            self.settings = self._read_settings()
            self._configure()
        except (MapError, ValueError) as exc:
            self.get_logger().error(f"configure failed: {exc}")
            self.close()
            return TransitionCallbackReturn.FAILURE
        self.configured = True
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Activate the publishers, then subscribe and serve."""
        result = super().on_activate(state)
        self._activate()
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop subscribing and serving, then deactivate the publishers."""
        self._deactivate()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Release the map, localizer, worker and publishers."""
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """From any state: stop what runs and release it."""
        if self._io or self._cloud_sub is not None:
            self._deactivate()
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _release(self) -> None:
        """_cleanup once configured."""
        if self.configured:
            self._cleanup()
            self.configured = False


def main(argv: list[str] | None = None) -> int:
    """Console script `localizer_lifecycle`: the managed node, unconfigured until a lifecycle manager drives it."""
    return run(LifecycleLocalizerNode, argv)


if __name__ == "__main__":
    sys.exit(main())
