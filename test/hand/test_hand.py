"""Hand model: FK against closed forms, gradients, posed SDF against exact references, mounts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
import yourdfpy

from physgen_ros.geometry.grid import GridPlacement, voxel_centers
from physgen_ros.geometry.placement import canonical_placement
from physgen_ros.geometry.sdf import mesh_to_sdf
from physgen_ros.geometry.transforms import pose_matrix, se3_exp
from physgen_ros.geometry.urdf_mesh import posed_mesh
from physgen_ros.hand.description import HandDescription
from physgen_ros.hand.model import HandModel
from physgen_ros.hand.mount import (
    ICUB_HEAD_T_OPTICAL,
    FixedMount,
    KinematicMount,
    Pose,
    mount_from_dict,
)
from physgen_ros.resources import icub_model_file, urdf_dir

FIXTURES = Path(__file__).parent.parent / "fixtures"
TWO_LINK = FIXTURES / "two_link.urdf"


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rigid(rot: np.ndarray, t) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rot, t
    return out


def random_pose(rng: np.random.Generator, t) -> np.ndarray:
    return rigid(trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3], t)


@pytest.fixture(scope="module")
def two_link(tmp_path_factory) -> HandModel:
    # Coarser link volumes than the default keep this fixture's build under a second or two.
    return HandModel(TWO_LINK, fingertip_links=("link_2",), fingertip_points=[[0.035, 0, 0]],
                     sdf_voxel_m=0.002, cache_dir=tmp_path_factory.mktemp("two_link_sdf"))


@pytest.fixture(scope="module")
def icub(tmp_path_factory) -> HandModel:
    return HandModel.from_description(
        "icub_left_hand_mk3", cache_dir=tmp_path_factory.mktemp("icub_sdf"))


# ------------------------------------------------------------------------------ FK
def test_two_link_fk_matches_closed_form(two_link):
    rng = np.random.default_rng(0)
    q = rng.uniform(-1.5, 1.5, size=(5, 2))
    root = random_pose(rng, [0.1, -0.05, 0.4])
    tfs = two_link.link_transforms(torch.as_tensor(q), root)
    for b, (q1, q2) in enumerate(q):
        link_1 = root @ rigid(rot_z(q1), [0.05, 0.0, 0.0])
        link_2 = link_1 @ rigid(rot_y(q2), [0.08, 0.0, 0.0])
        np.testing.assert_allclose(tfs["base"][b].numpy(), root, atol=1e-12)
        np.testing.assert_allclose(tfs["link_1"][b].numpy(), link_1, atol=1e-12)
        np.testing.assert_allclose(tfs["link_2"][b].numpy(), link_2, atol=1e-12)
    # Tip of link_2 (0.035 along its x): closed form in the root frame.
    tip = two_link.fingertip_positions(torch.as_tensor(q)).numpy()[:, 0]
    expect = np.stack([
        np.array([0.05, 0, 0]) + rot_z(q1) @ (np.array([0.08, 0, 0]) + rot_y(q2) @ [0.035, 0, 0])
        for q1, q2 in q
    ])
    np.testing.assert_allclose(tip, expect, atol=1e-12)


def test_unbatched_inputs_give_unbatched_outputs(two_link):
    tfs = two_link.link_transforms({"joint_1": 0.3, "joint_2": -0.2})
    assert tfs["link_2"].shape == (4, 4)
    assert two_link.fingertip_positions({"joint_1": 0.3, "joint_2": -0.2}).shape == (1, 3)
    batched_root = np.stack([np.eye(4)] * 3)
    assert two_link.link_transforms(torch.zeros(2), batched_root)["base"].shape == (3, 4, 4)


def test_fk_gradients_match_finite_differences(two_link):
    rng = np.random.default_rng(1)
    root = torch.as_tensor(random_pose(rng, [0.0, 0.1, 0.3]))

    def tip_of_q(q):
        return two_link.fingertip_positions(q, root)

    q = torch.tensor([0.4, -0.7], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(tip_of_q, (q,), eps=1e-6, atol=1e-7)

    def tip_of_xi(xi):
        return two_link.fingertip_positions(q.detach(), root @ se3_exp(xi))

    xi = torch.tensor([0.01, -0.02, 0.03, 0.1, -0.2, 0.05], dtype=torch.float64,
                      requires_grad=True)
    assert torch.autograd.gradcheck(tip_of_xi, (xi,), eps=1e-6, atol=1e-7)
    zero = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(tip_of_xi, (zero,), eps=1e-6, atol=1e-7)


def test_icub_fk_matches_yourdfpy(icub):
    rng = np.random.default_rng(2)
    q = rng.uniform(icub.lower, icub.upper)
    tfs = icub.link_transforms(torch.as_tensor(q))
    ref = yourdfpy.URDF.load(str(icub_model_file("left_hand_mk3")), load_meshes=False)
    ref.update_cfg(dict(zip(icub.joint_names, q, strict=True)))
    for link in icub.urdf.link_map:
        np.testing.assert_allclose(tfs[link].numpy(), ref.get_transform(link, icub.root_link),
                                   atol=2e-6)


def test_se3_exp_and_rpy_match_closed_forms():
    rng = np.random.default_rng(3)
    xi = torch.as_tensor(rng.normal(size=(4, 6)))
    twist = torch.zeros(4, 4, 4, dtype=torch.float64)
    v, w = xi[:, :3], xi[:, 3:]
    twist[:, 0, 1], twist[:, 0, 2], twist[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    twist[:, 1, 0], twist[:, 2, 0], twist[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    twist[:, :3, 3] = v
    np.testing.assert_allclose(se3_exp(xi).numpy(), torch.matrix_exp(twist).numpy(), atol=1e-12)
    np.testing.assert_allclose(se3_exp(torch.zeros(6)).numpy(), np.eye(4), atol=0)
    r, p, y = 0.3, -0.5, 1.1
    expect = trimesh.transformations.euler_matrix(r, p, y, "sxyz")
    expect[:3, 3] = [1, 2, 3]
    np.testing.assert_allclose(pose_matrix([1, 2, 3], [r, p, y]), expect, atol=1e-12)


# ----------------------------------------------------------------------------- SDF
def _box_sdf(p, half):
    d = np.abs(p) - half
    return np.linalg.norm(np.maximum(d, 0), axis=-1) + np.minimum(d.max(axis=-1), 0)


def _cylinder_x_sdf(p, radius, x0, x1):
    # Capped cylinder along x from x0 to x1.
    d_rad = np.linalg.norm(p[..., 1:], axis=-1) - radius
    d_ax = np.abs(p[..., 0] - 0.5 * (x0 + x1)) - 0.5 * (x1 - x0)
    d = np.stack([d_rad, d_ax], -1)
    return np.linalg.norm(np.maximum(d, 0), axis=-1) + np.minimum(d.max(axis=-1), 0)


def test_two_link_sdf_matches_closed_form(two_link):
    rng = np.random.default_rng(4)
    root = random_pose(rng, [0.02, 0.0, 0.3])
    q = {"joint_1": 0.8, "joint_2": -0.6}
    tfs = {k: v.numpy() for k, v in two_link.link_transforms(q, root).items()}
    placement = GridPlacement(center=root[:3, :3] @ [0.09, 0.02, 0] + root[:3, 3],
                              half_extent=0.1)
    pts = placement.metric_points()

    def in_frame(name):
        inv = np.linalg.inv(tfs[name])
        return pts @ inv[:3, :3].T + inv[:3, 3]

    exact = np.minimum.reduce([
        _box_sdf(in_frame("base"), np.array([0.05, 0.02, 0.01])),
        _cylinder_x_sdf(in_frame("link_1"), 0.01, 0.0, 0.08),
        np.linalg.norm(in_frame("link_2") - [0.02, 0, 0], axis=-1) - 0.015,
    ]) / placement.half_extent
    ours = two_link.posed_sdf_numpy(q, placement, root)
    vox = placement.voxel_size_normalized
    band = np.abs(exact) < 2 * vox
    assert ours.shape == (64, 64, 64) and ours.dtype == np.float32
    assert np.abs(ours - exact)[band].mean() < 0.1 * vox
    assert ((ours < 0) == (exact < 0)).mean() > 0.999
    # Away from the links the value is a positive distance estimate, not a sign flip.
    far = exact > 8 * vox
    assert (ours[far] > 0).all()
    assert np.abs(ours - exact)[far].mean() < 1.5 * vox


@pytest.mark.parametrize("seed", [10, 11, 12])
def test_icub_sdf_matches_mesh2sdf(icub, seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(icub.lower, icub.upper)
    root = random_pose(rng, rng.uniform(-0.05, 0.05, 3) + [0, 0, 0.4])
    mesh = posed_mesh(icub.urdf, dict(zip(icub.joint_names, q, strict=True)))
    verts = mesh.vertices @ root[:3, :3].T + root[:3, 3]
    placement = canonical_placement(verts, icub.fingertip_positions(torch.as_tensor(q), root))
    ref = mesh_to_sdf(verts, mesh.faces, placement)
    ours = icub.posed_sdf_numpy(torch.as_tensor(q), placement, root)
    vox = placement.voxel_size_normalized
    band = np.abs(ref) < 2 * vox
    assert np.abs(ours - ref)[band].mean() <= 0.5 * vox
    assert ((ours < 0) == (ref < 0)).mean() >= 0.99


def test_sdf_is_differentiable_in_joints_and_root(icub):
    q = torch.as_tensor((icub.lower + icub.upper) / 2).requires_grad_(True)
    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    root = torch.as_tensor(pose_matrix([0, 0, 0.35]))
    mesh = icub.posed_mesh(q.detach(), root)
    placement = canonical_placement(mesh.vertices, mesh.vertices.mean(0, keepdims=True))
    sdf = icub.posed_sdf(q, placement, root @ se3_exp(xi))
    # Soft penalty on the hand interior: what non-interpenetration guidance differentiates.
    torch.relu(-sdf).sum().backward()
    for g in (q.grad, xi.grad):
        assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0
    # Moving the hand along camera z by δ shifts the SDF: ∂/∂t_z of Σ s equals −Σ ∂s/∂z, which
    # is non-zero; check the sign of a finite difference agrees with the gradient.
    xi_z = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    total = icub.posed_sdf(q.detach(), placement, se3_exp(xi_z) @ root).sum()
    total.backward()
    step = torch.tensor([0, 0, 1e-3, 0, 0, 0], dtype=torch.float64)
    with torch.no_grad():
        fd = (icub.posed_sdf(q.detach(), placement, se3_exp(step) @ root).sum()
              - icub.posed_sdf(q.detach(), placement, se3_exp(-step) @ root).sum()) / 2e-3
    assert np.isclose(float(xi_z.grad[2]), float(fd), rtol=0.1)


# ------------------------------------------------------------------------ bad input
def test_bad_joint_input_raises(two_link):
    with pytest.raises(ValueError, match="NaN"):
        two_link.link_transforms({"joint_1": float("nan"), "joint_2": 0.0})
    with pytest.raises(ValueError, match=r"unknown joint names.*elbow"):
        two_link.link_transforms({"joint_1": 0.0, "joint_2": 0.0, "elbow": 0.0})
    with pytest.raises(ValueError, match=r"missing joints.*joint_2"):
        two_link.link_transforms({"joint_1": 0.0})
    with pytest.raises(ValueError, match=r"beyond the limits.*joint_1"):
        two_link.link_transforms({"joint_1": 90.0, "joint_2": 0.0})
    with pytest.raises(ValueError, match="shape"):
        two_link.link_transforms(torch.zeros(3))
    with pytest.raises(ValueError, match="shape"):
        two_link.link_transforms(torch.zeros(2, 2, 2))
    with pytest.raises(ValueError, match="NaN"):
        two_link.link_transforms(torch.tensor([0.0, float("inf")]))
    with pytest.raises(ValueError, match="camera_T_root must have shape"):
        two_link.link_transforms(torch.zeros(2), np.eye(3))
    with pytest.raises(ValueError, match="rotation"):
        two_link.link_transforms(torch.zeros(2), np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="one configuration"):
        two_link.posed_sdf(torch.zeros(2, 2), GridPlacement(np.zeros(3), 0.1))


def test_joint_limits_clamp_within_tolerance(two_link):
    q = two_link.joint_vector({"joint_1": 2.03, "joint_2": -2.04})
    np.testing.assert_allclose(q.numpy(), [2.0, -2.0])
    assert two_link.select({"joint_1": 0.1, "head_yaw": 3.0}) == {"joint_1": 0.1}


# --------------------------------------------------------------------- description
def test_description_loads_and_rejects_unknown_keys(tmp_path, icub):
    desc = icub.description
    assert desc is not None and desc.root_link == icub.root_link == "l_hand_palm_link"
    assert len(icub.joint_names) == 11
    assert icub.fingertip_points.shape == (4, 3)
    # The default mount puts the palm 0.35 m in front of the camera.
    np.testing.assert_allclose(desc.default_mount().transform()[:3, 3], [0, 0, 0.35])
    text = (urdf_dir() / "icub_left_hand_mk3.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text + "\nfinger_count: 5\n")
    with pytest.raises(ValueError, match=r"unknown hand description keys.*finger_count"):
        HandDescription.load(bad)
    with pytest.raises(ValueError, match="not found"):
        HandDescription.load("no_such_hand")


# --------------------------------------------------------------------------- mounts
def test_fixed_mount_applies_calibration_on_the_camera_side():
    mount = mount_from_dict({"camera_T_root": {"xyz": [0, 0, 0.4]},
                             "calibration": {"rpy": [0, 0, np.pi / 2]}})
    assert isinstance(mount, FixedMount)
    np.testing.assert_allclose(mount.transform(), rigid(rot_z(np.pi / 2), [0, 0, 0.4]),
                               atol=1e-12)
    with pytest.raises(ValueError, match="unknown fixed-mount keys"):
        mount_from_dict({"camera_T_root": {"xyz": [0, 0, 1]}, "offset": {}})
    with pytest.raises(ValueError, match="unknown pose keys"):
        Pose.from_dict({"xyz": [0, 0, 1], "quat": [0, 0, 0, 1]})


def test_kinematic_mount_two_link_closed_form():
    # Camera on link_1 (optical frame turned by π about z), hand root = link_2 shifted 1 cm.
    mount = KinematicMount(str(TWO_LINK), "link_1", "link_2",
                           camera_link_T_optical=Pose.from_dict({"rpy": [0, 0, np.pi]}),
                           hand_link_T_root=Pose.from_dict({"xyz": [0.01, 0, 0]}))
    assert set(mount.joint_names) == {"joint_2"}
    q2 = 0.7
    got = mount.transform({"joint_1": 1.3, "joint_2": q2, "other_joint": 5.0})
    expect = (rigid(rot_z(np.pi), [0, 0, 0]).T @ rigid(rot_y(q2), [0.08, 0, 0])
              @ rigid(np.eye(3), [0.01, 0, 0]))
    np.testing.assert_allclose(got, expect, atol=1e-12)
    with pytest.raises(ValueError, match="lacks the mount joints"):
        mount.transform({"joint_1": 0.0})


def test_icub_kinematic_mount_sees_the_left_hand_on_the_left():
    mount = mount_from_dict({"urdf": "icub:iCubGazeboV2_7", "camera_link": "head",
                             "hand_link": "l_hand", "camera_link_T_optical": ICUB_HEAD_T_OPTICAL})
    q = dict.fromkeys(mount.joint_names, 0.0)
    q.update(l_shoulder_pitch=-1.2, l_elbow=1.2)
    t = mount.transform(q)[:3, 3]
    # Forearm raised in front of the face: ahead of the camera (z > 0), on its left (x < 0).
    assert t[2] > 0.1 and t[0] < 0.0
    with pytest.raises(ValueError, match="not a link"):
        KinematicMount("icub:iCubGazeboV2_7", "left_eye", "l_hand")


def test_voxel_centres_and_link_boxes_cover_the_band(two_link):
    # Every voxel within the padding of a link must be evaluated from that link's volume: the
    # posed SDF near the surface never comes from the coarse far field.
    placement = GridPlacement(np.array([0.05, 0.0, 0.0]), 0.1)
    ours = two_link.posed_sdf_numpy({"joint_1": 0.0, "joint_2": 0.0}, placement)
    pts = voxel_centers(64) * 0.1 + [0.05, 0, 0]
    exact = _box_sdf(pts, np.array([0.05, 0.02, 0.01])) / 0.1
    near_box = (np.abs(exact) < 0.004 / 0.1) & (pts[..., 0] < 0.04)
    err = np.abs(ours - exact)[near_box] / placement.voxel_size_normalized
    # The coarse far field would be off by more than the 6 mm padding minus 4 mm here (≥ 0.6
    # voxel); trilinear interpolation of a 2 mm link volume near box edges stays well inside.
    assert err.mean() < 0.05 and err.max() < 0.3
