"""``reconstruction_node``: the held object's mesh and pose for the robot stack (lifecycle node).

A thin shell over :class:`physgen_ros.inference.pipeline.Reconstructor`:

- configure: read the parameters, load the Stage A checkpoint and the hand; activate: create
  the subscriptions, the service and the timers; deactivate/cleanup undo them. Started from
  its console script it brings itself to active unless ``autostart`` is false.
- Subscriptions (relative names): ``camera/image`` (rectified: the ``image_rect``
  convention), ``camera/camera_info``, ``masks/object``, ``masks/hand`` (optional: without it
  the hand mask is rendered from FK), ``joint_states``, ``tactile`` (optional: without it the
  reconstruction is touch-free and says so).
- QoS per input: sensor data QoS (best effort, volatile) with keep last 10 by default, which hears
  best-effort and reliable publishers alike and never holds a driver back. rclpy's standard
  read-only parameters ``qos_overrides.<topic>.subscription.{reliability,history,depth}``
  change it per input (``<topic>`` is the resolved name: ``/camera/image`` in the root
  namespace), e.g. ``-p qos_overrides./camera/image.subscription.reliability:=reliable`` for
  lossless delivery from a reliable publisher. They are declared on activate (``ros2 param
  list`` shows them then); a bad value fails the activation.
- Image, masks and camera_info are grouped by approximate time (``sync_slop``); joint_states
  and tactile are the latest at or before the image stamp within ``joint_max_age`` /
  ``tactile_max_age``. A newest group completed more than ``max_input_age`` ago on the
  node's clock (a camera that fell silent) fails the request, naming each image input and
  how long ago it last arrived.
- Frames of one grasp (``fusion_*``): earlier groups are kept (``fusion_history_frames``,
  ``fusion_history_spacing`` apart); a request fuses those of the newest frame's grasp
  (fingers and contacts unchanged, recent, from another viewpoint: ``inference.grasp_frames``)
  up to ``fusion_max_frames``, and the reply and ``/diagnostics`` (``last_views``) say how many
  and why the others were left out. Each frame's ``camera_T_root`` comes from the mount (the
  kinematic one moves with the joints); a fixed extrinsic gives no new viewpoint.
- ``~/reconstruct`` (std_srvs/Trigger) reconstructs the latest group on a worker thread; the
  answer says what failed (missing or stale input, malformed message, bad geometry) and the
  node keeps running. ``continuous: true`` reconstructs at up to ``max_rate`` Hz.
- Outputs, stamped with the image's stamp in its frame: ``~/object_marker``
  (visualization_msgs/Marker TRIANGLE_LIST), ``~/object_mesh`` (shape_msgs/Mesh),
  ``~/object_pose`` (geometry_msgs/PoseStamped); ``/diagnostics`` at 1 Hz, which also names
  any publisher on an input topic that DDS will not connect (``unheard_<input>``: incompatible
  QoS or another type; ``nodes/unheard.py``).

Callbacks only buffer and never call torch; reconstruction runs on a worker thread, and the
service callback is a coroutine that awaits it, so one SingleThreadedExecutor keeps every
input flowing during a long request. Not rclpy's MultiThreadedExecutor: in Jazzy it
re-submits every handler that sits in its thread pool's queue each time the wait set wakes, so
at 100 Hz inputs the queue and its bookkeeping grow until the node spends a whole core to take
under one message per second per input (measured: 101 % CPU, 0.7 Hz, joint_states 0.8 s
stale; docs/DEVELOPING.md, "Traps").
"""

from __future__ import annotations

import functools
import threading
import time
import traceback
from concurrent.futures import CancelledError, ThreadPoolExecutor
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TransformStamped
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.exceptions import InvalidHandle
from rclpy.guard_condition import GuardCondition
from rclpy.lifecycle import Node as LifecycleNode
from rclpy.lifecycle import State, TransitionCallbackReturn
from rclpy.qos_overriding_options import InvalidQosOverridesError, QoSOverridingOptions
from rclpy.service import Service
from rclpy.subscription import Subscription
from rclpy.task import Future
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from shape_msgs.msg import Mesh
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker

from msg_adapters.deferred import Deferred
from msg_adapters.reconstruction import (
    mesh_to_marker_cdr,
    mesh_to_shape_msg_cdr,
    pose_to_msg,
    prepare_cdr,
)
from physgen_ros import resources
from physgen_ros.inference.observation_builder import IMAGE_KEYS, ObservationBuilder
from physgen_ros.inference.pipeline import Reconstruction, Reconstructor
from physgen_ros.inference.sync import StaleInput
from physgen_ros.models.precision import precision_report
from physgen_ros.nodes.input_polling import InputPoller, PolledInputs, input_qos, take_queued
from physgen_ros.nodes.main_thread_jobs import MainThreadJobs
from physgen_ros.nodes.parameters import (
    PARAMETERS,
    builder_config,
    configure_reconstructor,
    mount_from,
)
from physgen_ros.nodes.status import NodeStats, fusion_summary
from physgen_ros.nodes.unheard import unheard_inputs


class ReconstructionNode(LifecycleNode):
    """The lifecycle node; ``reconstructor`` lets tests inject small models (not rclpy).

    ``jobs``: where reconstructions, and every other torch call of the node (the configure
    step's model load and precision probe), run — a worker thread by default, or a
    :class:`MainThreadJobs` that the owner serves on the main thread (the console script
    does). One thread only: a second thread running torch made every request 1.6-2.2× slower
    (libgomp's throttled waits, see ``main_thread_jobs``).
    """

    def __init__(
        self,
        node_name: str = "reconstruction_node",
        *,
        reconstructor: Reconstructor | None = None,
        jobs: MainThreadJobs | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(node_name, **kwargs)
        for name, default in PARAMETERS.items():
            self.declare_parameter(name, default)
        self._injected = reconstructor
        self.rec: Reconstructor | None = None
        self._handles: list[Any] = []
        self._group = ReentrantCallbackGroup()
        self._polled = PolledInputs()
        self._inputs: list[tuple[str, Subscription, Any]] = []  # key, subscription, callback
        self._poller: InputPoller | None = None  # takes the inputs while active
        self._unheard_logged: set[tuple[str, str]] = set()
        self._worker = jobs or ThreadPoolExecutor(max_workers=1, thread_name_prefix="reconstruct")
        self._busy = threading.Lock()
        self.stats = NodeStats((*IMAGE_KEYS, "joint_states", "tactile", "camera_T_root"))
        self._precision: dict | None = None  # precision_report, resolved on configure

    # ------------------------------------------------------------ lifecycle
    def on_configure(self, state: State) -> TransitionCallbackReturn:
        p = {n: self.get_parameter(n).value for n in PARAMETERS}

        def load() -> tuple[Reconstructor, dict]:
            rec = self._injected or Reconstructor.from_checkpoint(
                p["checkpoint"] or str(resources.default_checkpoint())
            )
            configure_reconstructor(rec, p)
            # resolved here, once: ``auto`` runs a torch probe, which must not run on the
            # executor thread (the diagnostics timer) — see main_thread_jobs
            return rec, precision_report(rec.cfg.sampler.precision)

        try:
            self.p = p
            # on the reconstructions' thread, whichever thread asked to configure (autostart
            # on the main thread, or a lifecycle manager's service call on the executor's)
            rec, self._precision = self._on_torch_thread(load)
            sampler = rec.cfg.sampler
            self.rec = rec
            self.builder = ObservationBuilder(rec.hand, mount_from(p, rec.hand), builder_config(p))
        except (ValueError, FileNotFoundError) as exc:
            self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        except CancelledError:
            self.get_logger().error("configure failed: the node is shutting down")
            return TransitionCallbackReturn.FAILURE
        prepare_cdr()  # the first answer would otherwise build the serialisers (~0.2 s)
        self.marker_pub = self.create_publisher(Marker, "~/object_marker", 1)
        self.mesh_pub = self.create_publisher(Mesh, "~/object_mesh", 1)
        self.pose_pub = self.create_publisher(PoseStamped, "~/object_pose", 1)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.get_logger().info(
            f"configured: model {rec.version}, hand {rec.hand.name}, {sampler.steps} steps, "
            f"k={rec.cfg.k}"
        )
        return TransitionCallbackReturn.SUCCESS

    def _on_torch_thread(self, fn: Any) -> Any:
        """``fn()`` on the thread that runs the reconstructions: the one thread of this process
        that runs torch (a second one makes libgomp throttle both; ``main_thread_jobs``)."""
        if isinstance(self._worker, MainThreadJobs):
            return self._worker.call(fn)
        return self._worker.submit(fn).result()

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        # key, type, topic; every input is taken serialised and decoded when a request uses it
        inputs = [
            ("image", Image, "camera/image"),
            ("camera_info", CameraInfo, "camera/camera_info"),
            ("object_mask", Image, "masks/object"),
            ("joint_states", JointState, "joint_states"),
        ]
        if self.p["use_hand_mask"]:
            inputs.append(("hand_mask", Image, "masks/hand"))
        if self.p["use_tactile"]:
            inputs.append(("tactile", PointCloud2, "tactile"))
        if self.p["camera_T_root_source"] == "topic":
            inputs.append(("camera_T_root", TransformStamped, "camera_T_root"))
        g = self._group
        poll_rate = float(self.p["input_poll_rate"])
        if not poll_rate > 0:
            self.get_logger().error(
                f"activate failed: input_poll_rate must be > 0, got {poll_rate}"
            )
            return TransitionCallbackReturn.FAILURE
        try:
            for key, msg_type, topic in inputs:
                callback = functools.partial(self._on_input, key, msg_type)
                sub = self.create_subscription(
                    msg_type,
                    topic,
                    callback,
                    input_qos(),  # a fresh profile: the overrides modify it in place
                    callback_group=self._polled,
                    qos_overriding_options=QoSOverridingOptions.with_default_policies(),
                    raw=True,
                )
                self._handles.append(sub)
                self._inputs.append((key, sub, callback))
        except (RuntimeError, ValueError, InvalidQosOverridesError) as exc:
            self.get_logger().error(f"activate failed: bad QoS override: {exc}")
            self._destroy_handles()
            return TransitionCallbackReturn.FAILURE
        self._wake = self.create_guard_condition(lambda: None, callback_group=g)
        self._handles += [
            self._wake,
            self.create_service(Trigger, "~/reconstruct", self._on_trigger, callback_group=g),
            self.create_timer(1.0, self._diagnostics, callback_group=g),
        ]
        self._poller = InputPoller(
            self._poll,
            1.0 / poll_rate,
            lambda exc: self._fail("internal_error", f"input poll: {type(exc).__name__}: {exc}"),
        )
        self._poller.start()
        if self.p["continuous"]:
            period = 1.0 / max(float(self.p["max_rate"]), 1e-3)
            self._handles.append(self.create_timer(period, self._continuous, callback_group=g))
        return super().on_activate(state)

    def _stop_poller(self) -> None:
        if self._poller is not None:
            self._poller.stop()
            self._poller = None

    def _destroy_handles(self) -> None:
        self._stop_poller()  # first: it takes from the subscriptions destroyed below
        # through the node, which also drops them from its lists (``handle.destroy()`` does not)
        for h in self._handles:
            if isinstance(h, Subscription):
                self.destroy_subscription(h)
            elif isinstance(h, Service):
                self.destroy_service(h)
            elif isinstance(h, GuardCondition):
                self.destroy_guard_condition(h)
            else:
                self.destroy_timer(h)
        self._handles, self._inputs = [], []

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        self._destroy_handles()
        return super().on_deactivate(state)

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        self.rec, self._precision = None, None
        return TransitionCallbackReturn.SUCCESS

    # ------------------------------------------------------------- inputs
    def _poll(self) -> None:
        """Take every queued input message (oldest first) and hand it to its callback."""
        take_queued(self._inputs, self._fail)

    def _fail(self, kind: str, message: str) -> str:
        if self.stats.fail(kind, message):  # each kind throttled on its own
            self.get_logger().warning(f"{kind}: {message}")
        return message

    def _on_input(self, key: str, msg_type: Any, raw: bytes) -> None:
        """Buffer one serialised message of input ``key``; one that cannot be is counted."""
        self.stats.count(key)
        try:
            self.builder.add(key, Deferred(raw, msg_type))
        except ValueError as exc:
            self._fail(f"malformed_{key}", f"{key}: {exc}")

    # -------------------------------------------------------- reconstruction
    def _run(self) -> tuple[bool, str]:
        t0 = time.perf_counter()
        try:
            obs = self.builder.observation()
            earlier, unusable = self.builder.frames()
            t_obs = time.perf_counter()
            rec = self.rec.reconstruct(obs, frames=earlier)
        except StaleInput as exc:
            return False, self._fail("stale_or_missing_input", str(exc))
        except ValueError as exc:
            return False, self._fail("bad_input", str(exc))
        except Exception as exc:  # a bug must fail this request, not stop the executor
            self.get_logger().error(f"reconstruction failed:\n{traceback.format_exc()}")
            return False, self._fail(
                "internal_error", f"internal error ({type(exc).__name__}: {exc}); see the log"
            )
        t_rec = time.perf_counter()
        try:
            self._publish(rec)
        except ValueError as exc:
            return False, self._fail("bad_output", f"cannot publish the reconstruction: {exc}")
        t_end = time.perf_counter()
        latency = (t_end - t0) * 1e3
        # where the time went (the bench's log shows it): the inputs, the model's stages, output
        stages_ms = {"observation": (t_obs - t0) * 1e3,
                     **{k.removesuffix("_ms"): v for k, v in rec.timings_ms.items()},
                     "publish": (t_end - t_rec) * 1e3}
        split = ", ".join(f"{k} {v:.0f}" for k, v in stages_ms.items())
        self.stats.succeeded(rec, latency)
        return True, (
            f"model {rec.model_version}: reconstructed in {latency:.0f} ms ({split} ms): "
            f"{len(rec.faces)} faces, "
            f"interpenetration {rec.interpenetration_cm3:.2f} cm³, touch "
            f"{'on' if rec.used_touch else 'off'}, {fusion_summary(rec, unusable)}"
        )

    def _publish(self, rec: Reconstruction) -> None:
        # serialised from numpy: no Python object per point (big meshes took seconds)
        marker = mesh_to_marker_cdr(rec.vertices, rec.faces, rec.stamp_ns, rec.frame_id)
        self.marker_pub.publish(marker)
        self.mesh_pub.publish(mesh_to_shape_msg_cdr(rec.vertices, rec.faces))
        self.pose_pub.publish(pose_to_msg(rec.position, rec.quaternion, rec.stamp_ns, rec.frame_id))

    async def _on_trigger(
        self, request: Trigger.Request, response: Trigger.Response
    ) -> Trigger.Response:
        # A coroutine: the executor polls it when it wakes and runs the input callbacks
        # meanwhile; the worker's done callback wakes it through the guard condition.
        if self.rec is None:
            response.success, response.message = False, "node is not configured"
            return response
        if not self._busy.acquire(blocking=False):
            response.success, response.message = False, "a reconstruction is already running"
            return response
        try:
            done: Future = Future()
            self._worker.submit(self._run).add_done_callback(lambda job: self._finished(job, done))
            response.success, response.message = await done
        finally:
            self._busy.release()
        return response

    def _finished(self, job: Any, done: Future) -> None:
        """Worker thread: hand the request's outcome to the awaiting service coroutine."""
        try:
            done.set_result(job.result())
        except Exception as exc:  # cancelled at shutdown, or a bug outside _run's handlers
            done.set_result((False, f"internal error ({type(exc).__name__}: {exc})"))
        try:
            self._wake.trigger()
        except InvalidHandle:  # deactivated meanwhile: nobody is waiting any more
            pass

    def _continuous(self) -> None:
        if (
            self.rec is not None
            and self.builder.sync.latest() is not None
            and self._busy.acquire(blocking=False)
        ):
            future = self._worker.submit(self._run)
            future.add_done_callback(lambda _f: self._busy.release())

    # ------------------------------------------------------------ diagnostics
    def _diagnostics(self) -> None:
        # precision: None until configured, and again after cleanup
        status = self.stats.status(
            f"{self.get_name()}: reconstruction", self._precision, self._unheard()
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)

    def _unheard(self) -> dict[str, list[str]]:
        """Input → the publishers on its topic that cannot reach it (each new one logged once)."""
        return unheard_inputs(self, self._inputs, self._unheard_logged)

    def destroy_node(self) -> None:
        self._stop_poller()  # destroyed while active: no deactivation stopped it
        self._worker.shutdown(wait=True, cancel_futures=True)
        super().destroy_node()
