"""The ``reconstruction_node`` console script: one process, the node on an executor thread
and every torch call on the main thread (``main_thread_jobs``: a second thread running torch
made every request 1.6-2.2× slower). The node itself is ``nodes/reconstruction_node.py``.
"""

from __future__ import annotations

import threading

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from physgen_ros.nodes.main_thread_jobs import MainThreadJobs
from physgen_ros.nodes.reconstruction_node import ReconstructionNode


def main(args: list[str] | None = None) -> None:
    """Console script ``reconstruction_node``: configure and activate unless autostart=false.

    The executor spins on a background thread; reconstructions run on the main thread.
    """
    rclpy.init(args=args)  # returns None on Jazzy: no context manager
    node = None
    executor = spin = None
    jobs = MainThreadJobs()
    try:
        node = ReconstructionNode(jobs=jobs)
        if node.get_parameter("autostart").value:
            node.trigger_configure()
            node.trigger_activate()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spin = threading.Thread(target=_spin, args=(executor,), name="executor", daemon=True)
        spin.start()
        jobs.serve(stop=lambda: not spin.is_alive() or not rclpy.ok())
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        jobs.shutdown()
        if executor is not None:
            # serve() returns as soon as rclpy.ok() is false, while the executor thread may
            # still be inside one of the node's callbacks: stop it and let it leave spin()
            # before the node's handles are destroyed under it
            executor.shutdown(timeout_sec=5.0)
            spin.join(timeout=5.0)
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def _spin(executor: SingleThreadedExecutor) -> None:
    try:
        executor.spin()
    except ExternalShutdownException:  # SIGINT / rclpy.shutdown: main() sees spin end
        pass
