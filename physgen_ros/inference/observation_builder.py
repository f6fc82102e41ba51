"""Messages → :class:`~physgen_ros.inference.pipeline.Observation`: the buffering shared by the live
node and bag replay (ROS-free: it takes rclpy or rosbags messages through ``msg_adapters``).

Image, masks and camera_info are grouped by approximate time; joint_states and tactile are the
latest at or before the image stamp within their max age (``sync``). ``observation()`` builds
the newest complete observation and raises ``ValueError`` (``StaleInput`` for missing or old
inputs) naming what is wrong; malformed messages are converted when used, so one bad message
fails one request and not the stream. Every input may come as
``msg_adapters.deferred.Deferred`` (serialised, decoded only when used: the live node).

Two more rules for a robot whose inputs can stop or whose wrist turns:

- **Age on the node's clock.** The newest group is refused when it was completed longer than
  ``max_input_age`` ago on the receiving clock (monotonic; not the stamps, which a replayed
  bag keeps from its recording): a camera that fell silent gives ``StaleInput`` naming every
  image input and how long ago it last arrived, instead of a reconstruction of the past.
  0 turns the rule off.
- **Earlier frames.** ``history_frames`` earlier complete groups, ``history_spacing`` apart,
  are kept (serialised) for fusing the frames of one grasp; :meth:`frames` builds them,
  newest first, and names those it cannot build (``inference.grasp_frames`` then picks the
  ones of the current grasp).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from msg_adapters.camera_info import camera_info_to_intrinsics
from msg_adapters.deferred import message_stamp_ns, resolve
from msg_adapters.image import image_to_mask, image_to_rgb
from msg_adapters.joint_state import joint_state_to_positions
from msg_adapters.tactile import pointcloud2_to_readings
from msg_adapters.transform import transform_to_matrix
from physgen_ros.hand.model import HandModel
from physgen_ros.inference.pipeline import Observation
from physgen_ros.inference.sync import ApproximateTimeSync, LatestBefore, StaleInput

IMAGE_KEYS = ("image", "camera_info", "object_mask", "hand_mask")
POSE_SOURCES = ("mount", "topic")


@dataclass(frozen=True)
class BuilderConfig:
    """Synchronisation settings [s] and which optional inputs are expected."""

    sync_slop: float = 0.05
    joint_max_age: float = 0.2
    tactile_max_age: float = 0.2
    use_hand_mask: bool = True
    use_tactile: bool = True
    max_input_age: float = 1.0  # [s] on the receiving clock; 0: no bound
    history_frames: int = 8  # earlier groups kept for fusion (0: the newest only)
    history_spacing: float = 0.5  # [s] between kept groups (stamps)
    # where each frame's camera_T_root comes from: "mount" (the builder's mount: fixed, or
    # kinematic from joint_states) or "topic" (a TransformStamped stream, camera → hand root,
    # the latest at or before the image stamp within pose_max_age)
    camera_T_root_source: str = "mount"
    pose_max_age: float = 0.1

    def __post_init__(self) -> None:
        if min(self.sync_slop, self.joint_max_age, self.tactile_max_age, self.max_input_age,
               self.history_spacing) < 0:
            raise ValueError("sync_slop, ages and history_spacing must be ≥ 0 s")
        if self.history_frames < 0:
            raise ValueError(f"history_frames must be ≥ 0, got {self.history_frames}")
        if self.camera_T_root_source not in POSE_SOURCES:
            raise ValueError(f"camera_T_root_source must be one of {POSE_SOURCES}, "
                             f"got {self.camera_T_root_source!r}")
        if self.pose_max_age < 0:
            raise ValueError("pose_max_age must be ≥ 0 s")


class ObservationBuilder:
    """Buffers of one robot's inputs; ``mount`` maps joint_states to ``camera_T_root``.

    ``mount`` is a fixed (4, 4) ``camera_T_root`` or an object with ``transform(joints)``
    (``hand.mount.FixedMount`` / ``KinematicMount``).
    """

    def __init__(
        self, hand: HandModel, mount: Any, cfg: BuilderConfig | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.hand, self.cfg = hand, cfg or BuilderConfig()
        self.mount, self.clock = mount, clock
        keys = [k for k in IMAGE_KEYS if k != "hand_mask" or self.cfg.use_hand_mask]
        slop = int(self.cfg.sync_slop * 1e9)
        self.sync = ApproximateTimeSync(
            keys, slop, jump_ns=max(1_000_000_000, 2 * slop),
            history_size=self.cfg.history_frames,
            history_spacing_ns=int(self.cfg.history_spacing * 1e9),
        )
        # joints and tactile for the earlier frames too: ~1000 messages span 10 s at 100 Hz
        capacity = 200 if not self.cfg.history_frames else 2000
        self.joints = LatestBefore("joint_states", int(self.cfg.joint_max_age * 1e9), capacity)
        self.tactile = LatestBefore("tactile", int(self.cfg.tactile_max_age * 1e9), capacity)
        self.poses = LatestBefore("camera_T_root", int(self.cfg.pose_max_age * 1e9), capacity)
        self._received: dict[str, int] = {}  # input → the clock when it last arrived
        self._latest_received: int | None = None  # the clock when the newest group completed

    # --------------------------------------------------------------- inputs
    def add(self, key: str, msg: Any) -> None:
        """Buffer ``msg`` of input ``key`` (:data:`IMAGE_KEYS`, ``joint_states``, ``tactile``,
        ``camera_T_root``);
        ValueError when it cannot be buffered (no readable stamp, unknown key)."""
        if key in IMAGE_KEYS:
            self.add_image(key, msg)
        elif key == "joint_states":
            self.add_joint_state(msg)
        elif key == "tactile":
            self.add_tactile(msg)
        elif key == "camera_T_root":
            self.poses.add(message_stamp_ns(msg), msg)
        else:
            raise ValueError(f"unknown input {key!r}")

    def add_image(self, key: str, msg: Any) -> bool:
        """Buffer image / camera_info / mask ``msg``; True when it completes a group."""
        stamp = message_stamp_ns(msg)
        now = self.clock()
        self._received[key] = now
        done = self.sync.add(key, stamp, msg) is not None
        latest = self.sync.latest()
        if done and latest is not None and latest[0] == stamp:
            self._latest_received = now
        return done

    def add_joint_state(self, msg: Any) -> None:
        """Buffer a joint_states message; it is converted (and refused if malformed) when used."""
        self.joints.add(message_stamp_ns(msg), msg)

    def add_tactile(self, msg: Any) -> None:
        """Buffer a tactile message; it is converted (and refused if malformed) when used."""
        self.tactile.add(message_stamp_ns(msg), msg)

    # ---------------------------------------------------------- observation
    @staticmethod
    def _converted(buffer: LatestBefore, t: int, convert: Any) -> Any:
        """``convert`` of ``buffer``'s message for image stamp ``t``, errors named by stream."""
        msg = resolve(buffer.get(t)[1])
        try:
            return convert(msg)
        except ValueError as exc:
            raise ValueError(f"{buffer.name}: {exc}") from exc

    def _camera_T_root(self, positions: dict[str, float], t: int) -> np.ndarray:
        if self.cfg.camera_T_root_source == "topic":
            return self._converted(self.poses, t, transform_to_matrix)
        if isinstance(self.mount, np.ndarray):
            return self.mount
        return self.mount.transform(positions)

    def _check_age(self) -> None:
        if self.cfg.max_input_age <= 0 or self._latest_received is None:
            return
        now = self.clock()
        age = (now - self._latest_received) / 1e9
        if age <= self.cfg.max_input_age:
            return
        last = ", ".join(f"{k} {(now - t) / 1e9:.1f} s ago"
                         for k, t in sorted(self._received.items(), key=lambda kv: kv[1]))
        raise StaleInput(
            f"the newest synchronised image is {age:.1f} s old on the node's clock "
            f"(max_input_age {self.cfg.max_input_age} s); last received: {last}"
        )

    def observation(self) -> Observation:
        """The newest complete observation."""
        latest = self.sync.latest()
        if latest is None:
            seen = self.sync.status()
            missing = [k for k, v in seen.items() if v is None]
            raise StaleInput(
                "no synchronised image/masks/camera_info yet"
                + (
                    f" (never received: {', '.join(missing)})"
                    if missing
                    else f" (newest stamps differ by more than {self.cfg.sync_slop} s: {seen})"
                )
            )
        self._check_age()
        return self._build(*latest)

    def frames(self) -> tuple[list[Observation], list[dict]]:
        """The earlier frames kept (newest first) as observations, and a report entry for
        each that cannot be built (its stamp and why)."""
        out, failed = [], []
        for t, group in self.sync.recent():
            try:
                out.append(self._build(t, group))
            except ValueError as exc:
                failed.append({"stamp_ns": int(t), "fused": False,
                               "reason": f"not usable: {exc}", "angle_deg": None})
        return out, failed

    def _build(self, t: int, group: dict[str, Any]) -> Observation:
        group = {k: resolve(m) for k, m in group.items()}
        image = group["image"]
        rgb = image_to_rgb(image)
        intr = camera_info_to_intrinsics(group["camera_info"])
        obj = image_to_mask(group["object_mask"])
        hand_mask = image_to_mask(group["hand_mask"]) if "hand_mask" in group else None
        positions = self._converted(self.joints, t, joint_state_to_positions)
        missing = [n for n in self.hand.joint_names if n not in positions]
        if missing:
            got = sorted(positions)
            shown = ", ".join(got[:12]) + (f", … ({len(got)} in all)" if len(got) > 12 else "")
            raise ValueError(f"joint_states lacks the hand's joints {missing}; it has: "
                             f"{shown or 'no joints'}")
        q = {n: positions[n] for n in self.hand.joint_names}
        tactile = (
            self._converted(self.tactile, t, lambda m: pointcloud2_to_readings(m)[0])
            if self.cfg.use_tactile
            else None
        )
        return Observation(
            rgb=rgb,
            object_mask=obj,
            hand_mask=hand_mask,
            intrinsics=intr,
            joint_positions=q,
            camera_T_root=self._camera_T_root(positions, t),
            tactile=tactile,
            stamp_ns=t,
            frame_id=str(image.header.frame_id),
        )
