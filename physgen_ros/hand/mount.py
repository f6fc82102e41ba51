"""Where the hand is seen from: the camera → hand-root transform (rigid-pose helpers:
``geometry.transforms``).

A mount gives ``camera_T_root`` (4, 4): the pose of the hand model's root link in the camera
optical frame (REP 103: x right, y down, z forward) [m], i.e. ``p_camera = camera_T_root · p_root``.
Two kinds:

- :class:`FixedMount`: a fixed extrinsic from config (hand–eye calibration of a fixed camera).
- :class:`KinematicMount`: forward kinematics over a full-body URDF, from a camera link to a hand
  link, driven by joint_states.

Both take a calibration offset ``calibration`` applied on the camera side:
``camera_T_root = calibration · camera_T_root_nominal``. That is the form of a camera
(hand–eye) calibration error, the dominant one on the real robot (paper, real-world experiments).

Poses in config are ``{xyz: [x, y, z], rpy: [roll, pitch, yaw]}`` (URDF convention, metres and
radians: ``R = Rz(yaw) · Ry(pitch) · Rx(roll)``) or ``{matrix: 4x4}``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytorch_kinematics as pk
import torch

from physgen_ros.geometry.transforms import check_transform, pose_matrix


@dataclass(frozen=True, eq=False)
class Pose:
    """A rigid transform from config: ``{xyz, rpy}`` or ``{matrix}``; ``.matrix`` is (4, 4)."""

    matrix: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        m = check_transform(self.matrix, "pose")
        m.setflags(write=False)
        object.__setattr__(self, "matrix", m)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> Pose:
        """``{xyz: [3], rpy: [3]}`` (either may be left out: zeros) or ``{matrix: [[4]]*4}``."""
        if data is None:
            return cls()
        if not isinstance(data, Mapping):
            raise ValueError(f"a pose must be a mapping with xyz/rpy or matrix, got {data!r}")
        unknown = set(data) - {"xyz", "rpy", "matrix"}
        if unknown:
            raise ValueError(f"unknown pose keys: {sorted(unknown)} (expected xyz, rpy or matrix)")
        if "matrix" in data:
            if {"xyz", "rpy"} & set(data):
                raise ValueError("give a pose either as matrix or as xyz/rpy, not both")
            return cls(np.asarray(data["matrix"], dtype=np.float64))
        return cls(pose_matrix(data.get("xyz", (0.0, 0.0, 0.0)), data.get("rpy", (0.0, 0.0, 0.0))))


@dataclass(frozen=True, eq=False)
class FixedMount:
    """Fixed extrinsic: ``camera_T_root = calibration · camera_T_root_nominal``.

    Parameters
    ----------
    camera_T_root : Pose
        Nominal pose of the hand root link in the camera optical frame [m].
    calibration : Pose
        Correction on the camera side (identity by default).
    """

    camera_T_root: Pose
    calibration: Pose = field(default_factory=Pose)

    def transform(self, joint_positions: Mapping[str, float] | None = None) -> np.ndarray:
        """``camera_T_root`` (4, 4) float64 [m]; ``joint_positions`` is accepted and unused."""
        return self.calibration.matrix @ self.camera_T_root.matrix


# iCub's ``head`` link has x to the robot's left, y up, z forward (zero neck angles). An optical
# frame (x right, y down, z forward) is that frame turned by π about z. The iCub models here
# carry no eye links, so the translation to the real camera is left to calibration.
ICUB_HEAD_T_OPTICAL = {"xyz": [0.0, 0.0, 0.0], "rpy": [0.0, 0.0, float(np.pi)]}


def _strip_urdf(text: bytes) -> bytes:
    """URDF text without ``<gazebo>``/``<sensor>`` blocks, which pytorch-kinematics' parser
    reports one warning line each for (hundreds on a full iCub) and does not use."""
    root = ET.fromstring(text)
    for tag in ("gazebo", "sensor"):
        for el in root.findall(tag):
            root.remove(el)
    return ET.tostring(root)


@dataclass(frozen=True, eq=False)
class KinematicMount:
    """Camera → hand root by forward kinematics over a full-body URDF.

    ``camera_T_root = calibration · (camera_link_T_optical)⁻¹ · camera_link_T_hand_link(q) ·
    hand_link_T_root``, where ``camera_link_T_hand_link`` goes up from the camera link to the two
    links' common ancestor and down to the hand link.

    Parameters
    ----------
    urdf : str
        Full-body URDF: a path, or ``icub:<robot>`` for an ``icub-models`` robot
        (e.g. ``icub:iCubGazeboV2_7``).
    camera_link, hand_link : str
        Links of that URDF: the one the camera is fixed to, the one the hand model is fixed to.
    camera_link_T_optical : Pose
        Camera optical frame in ``camera_link`` (for iCub's ``head``: :data:`ICUB_HEAD_T_OPTICAL`).
    hand_link_T_root : Pose
        The hand model's root link in ``hand_link`` (identity when the hand model's root is the
        body's hand link).
    calibration : Pose
        Correction on the camera side.
    """

    urdf: str
    camera_link: str
    hand_link: str
    camera_link_T_optical: Pose = field(default_factory=Pose)
    hand_link_T_root: Pose = field(default_factory=Pose)
    calibration: Pose = field(default_factory=Pose)
    _chains: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        from physgen_ros.resources import icub_model_file

        path = (
            icub_model_file(self.urdf[len("icub:") :])
            if self.urdf.startswith("icub:")
            else Path(self.urdf)
        )
        if not Path(path).is_file():
            raise ValueError(f"full-body URDF not found: {path}")
        text = _strip_urdf(Path(path).read_bytes())
        tree = pk.build_chain_from_urdf(text)
        links = set(tree.get_link_names())
        for role, link in (("camera_link", self.camera_link), ("hand_link", self.hand_link)):
            if link not in links:
                raise ValueError(f"{role} {link!r} is not a link of {path}")
        ancestor = _common_ancestor(text, self.camera_link, self.hand_link)
        up = pk.build_serial_chain_from_urdf(text, self.camera_link, ancestor)
        down = pk.build_serial_chain_from_urdf(text, self.hand_link, ancestor)
        object.__setattr__(
            self, "_chains", (up.to(dtype=torch.float64), down.to(dtype=torch.float64))
        )

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The joints the transform depends on (camera chain, then hand chain)."""
        up, down = self._chains
        return (*up.get_joint_parameter_names(), *down.get_joint_parameter_names())

    def transform(self, joint_positions: Mapping[str, float]) -> np.ndarray:
        """``camera_T_root`` (4, 4) float64 [m] at ``joint_positions`` [rad].

        A joint_states message carries the whole robot, so names this chain does not use are
        ignored; every joint in :attr:`joint_names` must be present and finite (a missing encoder
        would silently misplace the hand), else ``ValueError``.
        """
        missing = [n for n in self.joint_names if n not in joint_positions]
        if missing:
            raise ValueError(f"joint_positions lacks the mount joints {missing}")
        q = {n: float(joint_positions[n]) for n in self.joint_names}
        bad = [n for n, v in q.items() if not np.isfinite(v)]
        if bad:
            raise ValueError(f"joint positions are NaN or infinite for {bad}")
        mats = []
        for chain in self._chains:
            names = chain.get_joint_parameter_names()
            th = torch.tensor([[q[n] for n in names]], dtype=torch.float64)
            mats.append(chain.forward_kinematics(th).get_matrix()[0].numpy())
        anc_T_cam, anc_T_hand = mats
        cam_link_T_hand = np.linalg.inv(anc_T_cam) @ anc_T_hand
        nominal = (
            np.linalg.inv(self.camera_link_T_optical.matrix)
            @ cam_link_T_hand
            @ self.hand_link_T_root.matrix
        )
        return self.calibration.matrix @ nominal


HandMount = FixedMount | KinematicMount


def _common_ancestor(urdf_text: bytes, a: str, b: str) -> str:
    """Deepest link that is an ancestor of (or equal to) both links ``a`` and ``b``."""
    parent = {
        j.find("child").get("link"): j.find("parent").get("link")
        for j in ET.fromstring(urdf_text).findall("joint")
    }

    def lineage(name: str) -> list[str]:
        out = [name]
        while out[-1] in parent:
            out.append(parent[out[-1]])
        return out[::-1]  # root first

    common = [x for x, y in zip(lineage(a), lineage(b), strict=False) if x == y]
    if not common:
        raise ValueError(f"links {a!r} and {b!r} share no ancestor: the URDF is not one tree")
    return common[-1]


def mount_from_dict(data: Mapping[str, Any]) -> HandMount:
    """A mount from config; unknown keys are rejected.

    ``{camera_T_root: pose, calibration: pose}`` gives a :class:`FixedMount`;
    ``{urdf, camera_link, hand_link, camera_link_T_optical, hand_link_T_root, calibration}`` a
    :class:`KinematicMount`.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"mount config must be a mapping, got {type(data).__name__}")
    if "camera_T_root" in data:
        unknown = set(data) - {"camera_T_root", "calibration"}
        if unknown:
            raise ValueError(f"unknown fixed-mount keys: {sorted(unknown)}")
        return FixedMount(
            Pose.from_dict(data["camera_T_root"]), Pose.from_dict(data.get("calibration"))
        )
    keys = {
        "urdf",
        "camera_link",
        "hand_link",
        "camera_link_T_optical",
        "hand_link_T_root",
        "calibration",
    }
    unknown = set(data) - keys
    if unknown:
        raise ValueError(f"unknown kinematic-mount keys: {sorted(unknown)}")
    missing = {"urdf", "camera_link", "hand_link"} - set(data)
    if missing:
        raise ValueError(
            f"mount config needs camera_T_root (fixed) or urdf/camera_link/hand_link; "
            f"missing {sorted(missing)}"
        )
    return KinematicMount(
        urdf=str(data["urdf"]),
        camera_link=str(data["camera_link"]),
        hand_link=str(data["hand_link"]),
        camera_link_T_optical=Pose.from_dict(data.get("camera_link_T_optical")),
        hand_link_T_root=Pose.from_dict(data.get("hand_link_T_root")),
        calibration=Pose.from_dict(data.get("calibration")),
    )
