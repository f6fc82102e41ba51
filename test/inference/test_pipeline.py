"""Observation → Reconstruction on tiny untrained models: frames, determinism, bad input.

Untrained weights make the shape meaningless; what is checked is the path: placement from the
masks, the inputs the data engine also builds, the mesh in metres in the camera frame, the
pose convention, touch-free operation and the errors.
"""

from dataclasses import replace

import numpy as np
import pytest

from physgen_ros.data.samples import sample_observation
from physgen_ros.geometry.camera import Intrinsics
from physgen_ros.inference.hand_refine import HandRefineConfig
from physgen_ros.inference.pipeline import Observation, Reconstructor, ReconstructorConfig
from physgen_ros.inference.sampler_config import SamplerConfig
from physgen_ros.models.flow import FlowTransformer
from physgen_ros.models.flow_config import flow_tiny
from physgen_ros.models.vae import StructureVAE, vae_tiny

FAST = SamplerConfig(steps=3)


@pytest.fixture(scope="module")
def setup(grasp_sample):
    hand, sensors, arrays, meta = grasp_sample
    obs = replace(sample_observation(arrays, meta), stamp_ns=123, frame_id="cam")
    rec = Reconstructor(
        StructureVAE(vae_tiny()),
        FlowTransformer(flow_tiny()),
        hand,
        sensors,
        ReconstructorConfig(sampler=FAST),
    )
    return rec, obs, (arrays, meta)


def test_reconstruction_is_in_the_camera_frame_and_deterministic(setup):
    rec, obs, _ = setup
    a = rec.reconstruct(obs)
    b = rec.reconstruct(obs)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    assert a.frame_id == "cam" and a.stamp_ns == 123 and a.used_touch
    # the mesh lies in the grid, which sits around the hand in front of the camera
    assert a.placement.contains(a.vertices, margin_voxels=-1).all()
    assert 0.1 < a.placement.center[2] < 1.0
    tips = rec.hand.fingertip_positions(obs.joint_positions, obs.camera_T_root).numpy()
    assert a.placement.metric_to_normalized(tips)[:, 2].mean() == pytest.approx(0, abs=1e-9)
    # pose: a proper rotation with columns ordered by decreasing extent
    assert np.allclose(a.rotation.T @ a.rotation, np.eye(3), atol=1e-9)
    assert np.linalg.det(a.rotation) == pytest.approx(1.0)
    assert a.extents[0] >= a.extents[1] >= a.extents[2]
    assert set(a.timings_ms) >= {"hand_ms", "inputs_ms", "encode_ms", "sample_ms", "mesh_ms"}
    assert a.interpenetration_cm3 >= 0 and a.contact_residual_mm >= 0


def test_best_of_k_and_touch_free(setup):
    rec, obs, _ = setup
    r = rec.reconstruct(obs, k=2)
    assert len(r.energies) == 2 and r.best == int(np.argmin(r.energies))
    no_touch = Observation(**{**obs.__dict__, "contact_points": None})
    free = rec.reconstruct(no_touch)
    assert not free.used_touch and free.contact_residual_mm is None


def test_hand_refinement_and_bf16_run_through_the_pipeline(setup):
    rec, obs, _ = setup
    cfg = replace(
        FAST,
        steps=4,
        precision="bf16",
        guidance=replace(FAST.guidance, start_step=0),
        refine=HandRefineConfig(enabled=True),
    )
    r = rec.reconstruct(obs, sampler=cfg)
    rep = r.hand_refinement
    assert rep is not None and rep["enabled"] and rep["updates"] + rep["rejected"] == 4
    assert rep["translation_mm"] <= 10.0 + 1e-6
    # the reported residuals use the corrected hand: camera_T_root differs by that offset
    moved = np.linalg.norm(r.camera_T_root[:3, 3] - obs.camera_T_root[:3, 3])
    assert (moved > 0) == (rep["translation_mm"] > 0 or rep["rotation_deg"] > 0)
    assert r.pose_dict()["hand_refinement"] == rep
    plain = rec.reconstruct(obs)
    assert plain.hand_refinement is None
    np.testing.assert_array_equal(plain.camera_T_root, obs.camera_T_root)


def test_hand_mask_is_rendered_when_missing(setup):
    rec, obs, _ = setup
    rendered = rec.reconstruct(Observation(**{**obs.__dict__, "hand_mask": None}))
    given = rec.reconstruct(obs)
    # the renderer is the data engine's: the same mask, hence the same grid
    np.testing.assert_allclose(rendered.placement.center, given.placement.center, atol=1e-9)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"object_mask": "empty"}, "object mask is empty"),
        ({"object_mask": "small"}, "object mask is"),
        ({"joint_positions": "nan"}, "NaN"),
        ({"joint_positions": "unknown"}, "unknown joint names"),
        ({"camera_T_root": "behind"}, "behind the camera"),
        ({"intrinsics": "wrong"}, "camera_info says"),
    ],
)
def test_bad_observations_raise(setup, change, message):
    rec, obs, _ = setup
    fields = dict(obs.__dict__)
    key, what = next(iter(change.items()))
    if what == "empty":
        fields[key] = np.zeros_like(obs.object_mask)
    elif what == "small":
        fields[key] = obs.object_mask[:-1]
    elif what == "nan":
        fields[key] = {**obs.joint_positions, next(iter(obs.joint_positions)): float("nan")}
    elif what == "unknown":
        fields[key] = {**obs.joint_positions, "r_elbow": 0.1}
    elif what == "behind":
        flip = np.diag([1.0, -1.0, -1.0, 1.0])  # rotate the scene half a turn about x
        fields[key] = flip @ obs.camera_T_root
    elif what == "wrong":
        fields[key] = Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    with pytest.raises(ValueError, match=message):
        rec.reconstruct(Observation(**fields))


def test_reconstruct_cli_writes_every_output(setup, tmp_path, capsys):
    import json

    from physgen_ros.cli import main
    from physgen_ros.data.storage import write_shard
    from physgen_ros.models.checkpoint import save_checkpoint

    rec, _, sample = setup
    write_shard(tmp_path / "data", 0, [sample])
    stage_a = tmp_path / "stage_a"
    save_checkpoint(stage_a / "vae", rec.vae)
    save_checkpoint(stage_a / "flow", rec.flow)
    (stage_a / "stage_a.json").write_text(json.dumps(
        {"version": "3.1.4", "hand": "icub_left_hand_mk3", "fusion": {"model_evidence": "fused"}}
    ))
    # the folder's fusion defaults: what that model was trained to read
    assert Reconstructor.from_checkpoint(stage_a).cfg.fusion.model_evidence == "fused"
    out = tmp_path / "out"
    code = main(
        [
            "reconstruct",
            f"{tmp_path / 'data'}:0",
            "--out",
            str(out),
            "--checkpoint",
            str(stage_a),
            "--steps",
            "2",
            "--no-guidance",
        ]
    )
    assert code == 0
    for name in ("object.ply", "object.glb", "pose.json", "preview.png", "metrics.json"):
        assert (out / name).stat().st_size > 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["cd"] >= 0 and 0 <= metrics["fscore"] <= 1
    pose = json.loads((out / "pose.json").read_text())
    assert pose["frame_id"] == "camera_color_optical_frame" and len(pose["orientation_xyzw"]) == 4
    assert pose["model_version"] == "3.1.4"  # the folder's, on every result
    assert (
        main(
            [
                "reconstruct",
                f"{tmp_path / 'data'}:0",
                "--out",
                str(out),
                "--checkpoint",
                str(tmp_path),
            ]
        )
        == 2
    )  # not a Stage A folder: a clear error
    assert "stage_a.json" in capsys.readouterr().err


def test_replay_of_a_sample_bag_matches_the_direct_reconstruction(setup, tmp_path):
    import json

    from physgen_ros.data.bags import sample_to_bag
    from physgen_ros.data.shapes import rebuild_object
    from physgen_ros.replay.bag_replay import replay_bag

    rec, obs, (arrays, meta) = setup
    bag = sample_to_bag(
        arrays,
        meta,
        tmp_path / "bag",
        rec.sensors,
        rec.hand.root_link,
        object_mesh=rebuild_object(meta["object"]).mesh,
    )
    # the first frame only: that every frame of a bag is replayed, and twice to the same
    # bytes, is test/replay/test_replay_equals_node.py's (each frame's metrics cost ~10 s)
    first = replay_bag(bag, rec, tmp_path / "a", max_frames=1)
    assert first["reconstructed"] == 1 and first["failed"] == 0
    # the bag path (tactile taxels → FK contacts) gives the direct path's mesh
    direct = rec.reconstruct(obs)
    pose = json.loads((tmp_path / "a" / "frame_0000" / "pose.json").read_text())
    np.testing.assert_allclose(pose["position_m"], direct.position, atol=1e-6)
    assert (tmp_path / "a" / "frame_0000" / "metrics.json").is_file()


def test_principal_pose_of_a_rotated_box_is_its_axes():
    import trimesh

    from physgen_ros.inference.pipeline import principal_pose

    rot = trimesh.transformations.rotation_matrix(0.4, [0.3, -0.5, 0.8])
    box = trimesh.creation.box(extents=(0.12, 0.05, 0.02), transform=rot)
    box.apply_translation([0.01, -0.02, 0.4])
    c, axes, ext = principal_pose(box.vertices, box.faces)
    np.testing.assert_allclose(c, [0.01, -0.02, 0.4], atol=1e-9)
    np.testing.assert_allclose(ext, [0.12, 0.05, 0.02], atol=1e-9)
    # each column is ± the box's own axis, in a right-handed frame
    np.testing.assert_allclose(np.abs(axes.T @ rot[:3, :3]), np.eye(3), atol=1e-9)
    assert np.linalg.det(axes) == pytest.approx(1.0)


def test_lifted_models_get_the_data_engines_lifted_evidence(setup):
    # one code path: the live node and replay reconstruct through Reconstructor, training
    # reads stored samples through train.flow_data.sample_lifted_evidence; for the same masks,
    # intrinsics and placement they must give the same volume
    from physgen_ros.train.flow_data import sample_lifted_evidence

    rec, obs, (arrays, meta) = setup
    lifted_flow = FlowTransformer(replace(flow_tiny(), lifted=True))
    lifted_rec = Reconstructor(rec.vae, lifted_flow, rec.hand, rec.sensors, rec.cfg)
    r = lifted_rec.reconstruct(obs)
    assert r.lifted is not None and r.lifted.shape == (4, 64, 64, 64)
    engine = sample_lifted_evidence(arrays, meta, r.placement)
    np.testing.assert_array_equal(r.lifted, engine.astype(np.uint8))
    # the visible cone and the seen-free space are both there, and channels exclude each other
    assert r.lifted[0].sum() > 0 and r.lifted[2].sum() > 0 and r.lifted.sum(0).max() == 1
    assert rec.reconstruct(obs).lifted is None  # the paper's model has no lifted stream
    # with the depth-prior channel (model 0.8.0 on): the same volume both ways, anchored on the
    # same contacts
    prior_flow = FlowTransformer(replace(flow_tiny(), lifted=True, lifted_depth_prior=True))
    prior_rec = Reconstructor(rec.vae, prior_flow, rec.hand, rec.sensors, rec.cfg)
    r5 = prior_rec.reconstruct(obs)
    assert r5.lifted.shape == (5, 64, 64, 64)
    np.testing.assert_array_equal(r5.lifted[:4], r.lifted)
    engine5 = sample_lifted_evidence(arrays, meta, r5.placement, depth_prior=True)
    np.testing.assert_array_equal(r5.lifted, engine5.astype(np.uint8))
    assert 0 < r5.lifted[4].sum() < r5.lifted[4].size
    # without a tactile source, anchored at the fingertips both ways (what a variant trained
    # without touch is trained on: train.flow_data's touch=False)
    blind = prior_rec.reconstruct(obs, drop=("touch",))
    engine_blind = sample_lifted_evidence(arrays, meta, blind.placement, depth_prior=True,
                                          with_contacts=False)
    np.testing.assert_array_equal(blind.lifted, engine_blind.astype(np.uint8))


def test_dropped_inputs_never_reach_the_model(setup):
    """The evaluation's inference-time ablations: "touch" as if no tactile source existed,
    "hand" without the flow model's hand/touch stream; the grid stays the same."""
    rec, obs, _ = setup
    assert obs.has_touch and len(obs.contact_points) > 0
    seen = []
    encode = rec.flow.encode

    def spy(image, object_mask, hand_mask, hand_latent, touch, lifted):
        seen.append((hand_latent is not None, touch is not None))
        return encode(image, object_mask, hand_mask, hand_latent, touch, lifted)

    rec.flow.encode = spy
    try:
        full = rec.reconstruct(obs)
        no_touch = rec.reconstruct(obs, drop=("touch",))
        no_hand = rec.reconstruct(obs, drop=("hand",))
        vision = rec.reconstruct(obs, drop=("hand", "touch"))
    finally:
        del rec.flow.encode
    assert seen == [(True, True), (True, False), (False, True), (False, False)]
    assert full.used_touch and not no_touch.used_touch and not vision.used_touch
    assert no_touch.contact_residual_mm is None and len(no_touch.contact_points) == 0
    assert no_hand.used_touch  # the guidance still has the contacts
    assert full.placement == no_touch.placement == no_hand.placement == vision.placement
    with pytest.raises(ValueError, match="cannot drop"):
        rec.reconstruct(obs, drop=("image",))
