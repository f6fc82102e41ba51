"""Several frames of one grasp through the Reconstructor (tiny untrained models with the
lifted stream): every usable frame's evidence reaches the reference grid, a frame that
cannot be used is named and left out, and no frames is the single-view path."""

from dataclasses import replace

import numpy as np
import pytest
from scipy import ndimage

from physgen_ros.data.samples import sample_observation
from physgen_ros.geometry.fused import relative_pose
from physgen_ros.inference.grasp_frames import FusionConfig
from physgen_ros.inference.pipeline import Reconstructor, ReconstructorConfig
from physgen_ros.inference.sampler_config import SamplerConfig
from physgen_ros.models.flow import FlowTransformer
from physgen_ros.models.flow_config import flow_tiny
from physgen_ros.models.vae import StructureVAE, vae_tiny


@pytest.fixture(scope="module")
def setup(grasp_views):
    hand, sensors, views = grasp_views
    obs = [replace(sample_observation(a, m), stamp_ns=100 + i) for i, (a, m) in enumerate(views)]
    flow = FlowTransformer(replace(flow_tiny(), lifted=True, lifted_depth_prior=True))
    rec = Reconstructor(StructureVAE(vae_tiny()), flow, hand, sensors,
                        ReconstructorConfig(sampler=SamplerConfig(steps=2)))
    return rec, obs


FUSED = FusionConfig(model_evidence="fused")  # the model reads every frame's evidence


def test_fused_frames_carve_the_reference_evidence_and_are_reported(setup):
    rec, (ref, *others) = setup
    one = rec.reconstruct(ref)
    three = rec.reconstruct(ref, frames=others, fusion=FUSED)
    assert one.views == 1 and three.views == 3
    assert [f["stamp_ns"] for f in three.frames] == [100, 101, 102]
    assert all(f["fused"] and f["reason"] is None for f in three.frames)
    assert three.frames[0]["angle_deg"] == 0.0
    assert all(f["angle_deg"] > 1.0 for f in three.frames[1:])  # the engine's random views
    free1, free3 = one.lifted[2].astype(bool), three.lifted[2].astype(bool)
    assert (free3 >= free1).all() and free3.sum() > free1.sum()  # carved, never un-carved
    np.testing.assert_array_equal(one.lifted[4], three.lifted[4])  # the reference's prior
    assert three.placement == one.placement  # the reference places the grid
    assert three.pose_dict()["views"] == 3 and len(three.pose_dict()["frames"]) == 3


def test_a_model_reading_the_reference_alone_is_only_carved_by_the_others(setup):
    rec, (ref, *others) = setup
    one = rec.reconstruct(ref)
    assert rec.cfg.fusion.model_evidence == "reference"  # the default: 1.0.0 trained on one view
    three = rec.reconstruct(ref, frames=others, fusion=FusionConfig(fill_min_views=None))
    assert three.views == 3
    np.testing.assert_array_equal(three.lifted, one.lifted)  # what the model read
    # the same sample (same input, same seed), cut to the hull of all three views
    assert (three.sdf >= one.sdf - 1e-6).all() and (three.sdf > one.sdf + 1e-6).any()
    fused = rec.reconstruct(ref, frames=others, fusion=FUSED)
    free = fused.lifted[2].astype(bool)
    deep = ndimage.distance_transform_edt(free) > 2.0
    assert (three.sdf[deep] > 0).all()  # the hull is the fused one
    with pytest.raises(ValueError, match="model_evidence"):
        FusionConfig(model_evidence="both")


def test_no_frames_is_the_single_view_path(setup):
    rec, (ref, *_) = setup
    a, b = rec.reconstruct(ref), rec.reconstruct(ref, frames=())
    np.testing.assert_array_equal(a.sdf, b.sdf)
    assert a.frames == b.frames and len(a.frames) == 1


def test_a_frame_that_cannot_be_used_is_named_and_left_out(setup):
    rec, (ref, v1, v2) = setup
    empty = replace(v1, object_mask=np.zeros_like(v1.object_mask))
    bad_pose = replace(v2, camera_T_root=np.full((4, 4), np.nan))
    r = rec.reconstruct(ref, frames=[empty, bad_pose])
    assert r.views == 1
    assert not r.frames[1]["fused"] and "object mask is empty" in r.frames[1]["reason"]
    assert not r.frames[2]["fused"] and "camera_T_root" in r.frames[2]["reason"]
    np.testing.assert_array_equal(r.lifted, rec.reconstruct(ref).lifted)


def test_another_frames_contacts_reach_the_reference_through_the_root(setup):
    rec, (ref, v1, _) = setup
    assert len(ref.contact_points) >= 2
    missing_one = replace(ref, contact_points=ref.contact_points[1:])
    # a contact fewer is another grasp by default (grasp_frames); not with this tolerance
    r = rec.reconstruct(missing_one, frames=[v1],  # the exact root transform: no correction
                        fusion=FusionConfig(contact_tolerance=1.0, align_max_shift_m=0.0))
    assert r.views == 2
    ref_T_v1 = relative_pose(ref.camera_T_root, v1.camera_T_root)
    through_root = v1.contact_points[0] @ ref_T_v1[:3, :3].T + ref_T_v1[:3, 3]
    # the reference's own contacts, then v1's that it lacks, carried through the root: the
    # same grasp, so it lands on the contact the reference did not report
    np.testing.assert_array_equal(r.contact_points[:-1], ref.contact_points[1:])
    np.testing.assert_allclose(r.contact_points[-1], through_root, atol=1e-9)
    np.testing.assert_allclose(through_root, ref.contact_points[0], atol=1e-5)


def test_the_fused_shape_is_carved_to_the_visual_hull_of_the_frames(setup):
    rec, (ref, *others) = setup
    carved = rec.reconstruct(ref, frames=others, fusion=FUSED)
    free = carved.lifted[2].astype(bool)
    # nothing of the object where a view saw through, beyond the margin of one voxel
    deep = ndimage.distance_transform_edt(free) > 2.0
    assert deep.sum() > 1000 and (carved.sdf[deep] > 0).all()
    loose = Reconstructor(rec.vae, rec.flow, rec.hand, rec.sensors,
                          replace(rec.cfg, fusion=replace(FUSED, carve_margin_voxels=None)))
    uncarved = loose.reconstruct(ref, frames=others)
    np.testing.assert_array_equal(carved.lifted, uncarved.lifted)
    assert (carved.sdf >= uncarved.sdf - 1e-6).all()  # carving only removes
    with pytest.raises(ValueError, match="margin"):
        FusionConfig(carve_margin_voxels=-1.0)


def test_where_the_carved_shape_misses_two_views_silhouettes_the_hull_is_added(
        setup, monkeypatch):
    import physgen_ros.inference.pipeline as pipeline

    rec, (ref, *others) = setup
    # the tiny model's carved blob covers every silhouette; cut all of it but its lowest
    # grid layers off after the carve, as a sample that falls short would be
    cut = pipeline.carve_free_space

    def carve_and_cut(sdf, free, margin):
        out = cut(sdf, free, margin)
        out[8:] = np.maximum(out[8:], 0.05)
        return out

    monkeypatch.setattr(pipeline, "carve_free_space", carve_and_cut)
    short = rec.reconstruct(ref, frames=others, fusion=FusionConfig(fill_min_views=None))
    filled = rec.reconstruct(ref, frames=others)  # the default: 2 frames' votes
    assert rec.cfg.fusion.fill_min_views == 2
    added = (filled.sdf < 0) & ~(short.sdf < 0)
    assert added.sum() > 100 and (filled.sdf <= short.sdf + 1e-6).all()  # only added
    free = _fused_free(rec, ref, others)
    assert not (added & free).any()  # inside the views' hull
    assert not (added & (filled.hand_sdf < 0)).any()  # and never inside the fingers
    with pytest.raises(ValueError, match="fill_min_views"):
        FusionConfig(fill_min_views=0)


def _fused_free(rec, ref, others):
    """The fused free channel: what some view saw through."""
    return rec.reconstruct(ref, frames=others, fusion=replace(FUSED, fill_min_views=None)
                           ).lifted[2].astype(bool)


def test_each_frames_pose_is_corrected_against_its_hand_mask_before_fusing(setup):
    rec, (ref, v1, _) = setup
    true_ref_T_v1 = relative_pose(ref.camera_T_root, v1.camera_T_root)

    def shifted(obs, mm):
        pose = np.array(obs.camera_T_root)
        pose[:3, 3] += np.asarray(mm) * 1e-3  # hand-eye error across the line of sight
        # the contacts come through the same FK: they move with the believed hand
        return replace(obs, camera_T_root=pose,
                       contact_points=obs.contact_points + np.asarray(mm) * 1e-3)

    noisy_ref, noisy_v1 = shifted(ref, (6.0, -5.0, 0.0)), shifted(v1, (0.0, 0.0, 0.0))
    fz = FusionConfig(min_view_angle_deg=0.0)
    _, fused, report = rec.pose_frames(noisy_ref, [noisy_v1], fz)
    _, raw, _ = rec.pose_frames(noisy_ref, [noisy_v1], replace(fz, align_max_shift_m=0.0))

    root_v1 = np.append(v1.camera_T_root[:3, 3], 1.0)  # the hand root, seen from v1

    def err(ref_T):  # where v1's view of the hand lands in the reference camera [m]
        return np.linalg.norm((ref_T - true_ref_T_v1) @ root_v1)

    assert err(raw[0][1]) > 0.007  # uncorrected: the reference's 7.8 mm
    assert err(fused[0][1]) < 0.4 * err(raw[0][1])
    assert report[0]["alignment"]["applied"] and report[1]["alignment"]["applied"]
    assert "alignment" not in rec.pose_frames(ref, [v1], replace(fz, align_max_shift_m=0.0))[2][1]
