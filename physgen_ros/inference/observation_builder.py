"""Messages → :class:`~physgen_ros.inference.pipeline.Observation`: the buffering shared by the live
node and bag replay (ROS-free: it takes rclpy or rosbags messages through ``msg_adapters``).

Image, masks and camera_info are grouped by approximate time; joint_states and tactile are the
latest at or before the image stamp within their max age (``sync``). ``observation()`` builds
the newest complete observation and raises ``ValueError`` (``StaleInput`` for missing or old
inputs) naming what is wrong; malformed messages are converted when used, so one bad message
fails one request and not the stream. Every input may come as
``msg_adapters.deferred.Deferred`` (serialised, decoded only when used: the live node).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from msg_adapters.camera_info import camera_info_to_intrinsics
from msg_adapters.deferred import message_stamp_ns, resolve
from msg_adapters.image import image_to_mask, image_to_rgb
from msg_adapters.joint_state import joint_state_to_positions
from msg_adapters.tactile import pointcloud2_to_readings
from physgen_ros.hand.model import HandModel
from physgen_ros.inference.pipeline import Observation
from physgen_ros.inference.sync import ApproximateTimeSync, LatestBefore, StaleInput

IMAGE_KEYS = ("image", "camera_info", "object_mask", "hand_mask")


@dataclass(frozen=True)
class BuilderConfig:
    """Synchronisation settings [s] and which optional inputs are expected."""

    sync_slop: float = 0.05
    joint_max_age: float = 0.2
    tactile_max_age: float = 0.2
    use_hand_mask: bool = True
    use_tactile: bool = True

    def __post_init__(self) -> None:
        if min(self.sync_slop, self.joint_max_age, self.tactile_max_age) < 0:
            raise ValueError("sync_slop and max ages must be ≥ 0 s")


class ObservationBuilder:
    """Buffers of one robot's inputs; ``mount`` maps joint_states to ``camera_T_root``.

    ``mount`` is a fixed (4, 4) ``camera_T_root`` or an object with ``transform(joints)``
    (``hand.mount.FixedMount`` / ``KinematicMount``).
    """

    def __init__(self, hand: HandModel, mount: Any, cfg: BuilderConfig | None = None) -> None:
        self.hand, self.cfg = hand, cfg or BuilderConfig()
        self.mount = mount
        keys = [k for k in IMAGE_KEYS if k != "hand_mask" or self.cfg.use_hand_mask]
        slop = int(self.cfg.sync_slop * 1e9)
        self.sync = ApproximateTimeSync(keys, slop, jump_ns=max(1_000_000_000, 2 * slop))
        self.joints = LatestBefore("joint_states", int(self.cfg.joint_max_age * 1e9))
        self.tactile = LatestBefore("tactile", int(self.cfg.tactile_max_age * 1e9))

    # --------------------------------------------------------------- inputs
    def add(self, key: str, msg: Any) -> None:
        """Buffer ``msg`` of input ``key`` (:data:`IMAGE_KEYS`, ``joint_states``, ``tactile``);
        ValueError when it cannot be buffered (no readable stamp, unknown key)."""
        if key in IMAGE_KEYS:
            self.add_image(key, msg)
        elif key == "joint_states":
            self.add_joint_state(msg)
        elif key == "tactile":
            self.add_tactile(msg)
        else:
            raise ValueError(f"unknown input {key!r}")

    def add_image(self, key: str, msg: Any) -> bool:
        """Buffer image / camera_info / mask ``msg``; True when it completes a group."""
        return self.sync.add(key, message_stamp_ns(msg), msg) is not None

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

    def _camera_T_root(self, positions: dict[str, float]) -> np.ndarray:
        if isinstance(self.mount, np.ndarray):
            return self.mount
        return self.mount.transform(positions)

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
        t, group = latest
        group = {k: resolve(m) for k, m in group.items()}
        image = group["image"]
        rgb = image_to_rgb(image)
        intr = camera_info_to_intrinsics(group["camera_info"])
        obj = image_to_mask(group["object_mask"])
        hand_mask = image_to_mask(group["hand_mask"]) if "hand_mask" in group else None
        positions = self._converted(self.joints, t, joint_state_to_positions)
        missing = [n for n in self.hand.joint_names if n not in positions]
        if missing:
            raise ValueError(f"joint_states lacks the hand's joints {missing}")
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
            camera_T_root=self._camera_T_root(positions),
            tactile=tactile,
            stamp_ns=t,
            frame_id=str(image.header.frame_id),
        )
