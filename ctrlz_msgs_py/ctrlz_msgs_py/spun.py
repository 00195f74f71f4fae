"""An rclpy context of its own, spun in a background thread: :class:`SpunContext`.

For the conformance kit's fixtures (:mod:`.testing`), the tests and the benchmarks: they wait
in the foreground while the context's nodes are spun.
"""

import threading


class SpunContext:
    """
    An rclpy Context of its own in one ROS domain, its executor spun in a background thread
    (so that probes and tests can wait in the foreground); the nodes made by :meth:`node` are
    spun with it and destroyed by :meth:`close`. A context manager.

    :param domain_id: The ROS domain.
    :param events: Spin with rclpy's EventsExecutor (as the supervisor does: each callback as
        its event comes, no wait set rebuilt per wake over every entity) instead of the
        SingleThreadedExecutor. For many entities (benchmarks with hundreds of trainers).
    """

    def __init__(self, domain_id: int, events: bool = False):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.experimental import EventsExecutor
        self.domain_id = domain_id
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.executor = (EventsExecutor if events else SingleThreadedExecutor)(
            context=self.context)
        self.nodes = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        from rclpy._rclpy_pybind11 import InvalidHandle
        while not self._stop.is_set() and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except InvalidHandle:
                # An entity destroyed from another thread (a TrainerLink closed on one of these
                # nodes) while this one built its wait set: the next turn waits without it.
                # Uncaught, it ended this thread and nothing in the context was spun again.
                continue

    def node(self, name: str, namespace: str = ''):
        """:return: A new node in this context, spun from now on."""
        from rclpy.node import Node
        node = Node(name, namespace=namespace, context=self.context)
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def close(self) -> None:
        """Stop spinning, destroy the nodes, shut the context down."""
        import rclpy
        self._stop.set()
        self._thread.join(5)
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> 'SpunContext':
        return self

    def __exit__(self, *exc) -> None:
        self.close()
