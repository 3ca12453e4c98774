import numpy as np
import pytest

from conftest import assert_close
from stablepose import geometry, inference


def _four_fold():
    return np.stack([geometry.make_transform(geometry.rotation_about_axis([0, 0, 1], k * np.pi / 2),
                                             np.zeros(3)) for k in range(4)])


def test_average_of_identical_poses_is_that_pose():
    rng = np.random.default_rng(0)
    T = geometry.make_transform(geometry.random_rotation(rng), [0.1, 0.2, 0.7])
    assert_close(inference.average_poses(np.stack([T] * 3), [0.2, 0.9, 0.5]), T, atol=1e-12,
                 what="average")


def test_symmetric_hypotheses_are_reconciled_before_averaging():
    rng = np.random.default_rng(1)
    S = _four_fold()
    T = geometry.make_transform(geometry.random_rotation(rng), [0.0, 0.0, 0.8])
    noisy = [geometry.compose(T, geometry.make_transform(
        geometry.rotation_about_axis(rng.normal(size=3), 0.02), np.zeros(3)), S[k % 4])
        for k in range(6)]
    avg = inference.average_poses(np.stack(noisy), np.ones(6), symmetries=S)
    best = min(geometry.rotation_angle(avg[:3, :3], (T @ s)[:3, :3]) for s in S)
    assert best < 0.02
    naive = inference.average_poses(np.stack(noisy), np.ones(6))
    assert min(geometry.rotation_angle(naive[:3, :3], (T @ s)[:3, :3]) for s in S) > 0.2


def test_weights_pull_the_average():
    a = geometry.make_transform(np.eye(3), [0.0, 0, 0])
    b = geometry.make_transform(geometry.rotation_about_axis([0, 0, 1], 0.2), [0.1, 0, 0])
    avg = inference.average_poses(np.stack([a, b]), [3.0, 1.0])
    assert_close(avg[:3, 3], [0.025, 0, 0], atol=1e-12, what="weighted translation")
    assert 0.03 < geometry.rotation_angle(np.eye(3), avg[:3, :3]) < 0.07


def test_pose_from_axis_maps_the_model_axis_onto_the_prediction():
    T = inference.pose_from_axis([0.1, 0.0, 0.8], [0, 1, 1], [0, 0, 0.01], [0, 0, 1])
    assert_close(T[:3, :3] @ [0, 0, 1], np.array([0, 1, 1]) / np.sqrt(2), atol=1e-12, what="axis")
    assert_close(geometry.apply(T, [[0, 0, 0.01]])[0], [0.1, 0.0, 0.8], atol=1e-12, what="point")
    flipped = inference.pose_from_axis([0, 0, 1], [0, 0, -1], [0, 0, 0], [0, 0, 1])
    assert_close(flipped[:3, :3] @ [0, 0, 1], [0, 0, -1], atol=1e-12, what="opposite axis")


@pytest.mark.parametrize("call, message", [
    (lambda: inference.average_poses(np.zeros((0, 4, 4))), "G >= 1"),
    (lambda: inference.average_poses(np.stack([np.eye(4)] * 2), [0, 0]), "weights"),
    (lambda: inference.average_poses(np.full((1, 4, 4), np.nan)), "NaN"),
    (lambda: inference.average_poses(np.stack([np.eye(4)] * 2), symmetries=[
        geometry.make_transform(geometry.rotation_about_axis([0, 0, 1], np.pi), [0, 0, 0])]),
     "identity"),
    (lambda: inference.pose_from_axis([0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 1]), "non-zero"),
    (lambda: inference.average_axes([[0, 0, 0]], [[0, 0, 0]], [1], [0, 0, 0]), "non-zero"),
    (lambda: inference.average_axes([[0, 0, 0]], [[0, 0, 1]], [0], [0, 0, 0]), "weights"),
    (lambda: inference.average_axes([[0, 0, 0]] * 2, [[0, 0, 1]] * 2, [1, np.nan], [0, 0, 0]),
     "weights"),
    (lambda: inference.average_axes([[0, 0, 0]] * 2, [[0, 0, 1]], [1, 1], [0, 0, 0]),
     "one shape"),
])
def test_bad_input(call, message):
    with pytest.raises(ValueError, match=message):
        call()


# --------------------------------------------------------------------------- estimate_pose

@pytest.fixture(scope="module")
def estimator(tiny_run):
    return inference.StablePoseEstimator(tiny_run)


@pytest.fixture(scope="module")
def test_frames(tiny_dataset):
    from stablepose.data.bop import BopDataset

    ds = BopDataset(tiny_dataset, split="test")
    scene = ds.scene_ids()[0]
    return ds, [ds.frame(scene, im) for im in ds.image_ids(scene)]


def _requests(ds, frames):
    return [dict(depth=f.depth, camera=f.camera, mask=inst.mask_visib,
                 object_info=ds.models_info[inst.obj_id]) for f in frames
            for inst in f.instances if inst.mask_visib.sum() > 300]


def test_estimate_pose_end_to_end(estimator, test_frames):
    ds, frames = test_frames
    requests = _requests(ds, frames)
    results = estimator.estimate_batch(requests)
    assert len(results) == len(requests) >= 3
    for est in results:
        assert est.ok and est.route in inference.ROUTE_NAMES
        geometry.check_rigid(est.T_m2c)
        assert set(est.timings) == {"crop", "patches", "groups", "network", "average"}
        assert len(est.group_poses) == len(est.group_weights)
        if est.route == "stable groups":
            assert len(est.group_poses) >= 1 and np.all(est.group_weights >= 0)
    # One at a time gives the same poses as the batch (deterministic, padding-independent).
    single = inference.estimate_pose(**requests[0], model=estimator)
    assert_close(single.T_m2c, results[0].T_m2c, atol=1e-5, what="batched vs single")
    assert_close(single.patch_poses, results[0].patch_poses, atol=1e-5, what="patch poses")


def test_the_first_call_loads_the_kernels_untimed_once(estimator, test_frames, monkeypatch):
    """The process's first call estimates its first request once more before the timed
    estimates (so that loading the compiled kernels falls on no estimate's seconds); later
    calls do not, and the poses are those of a call without it."""
    ds, frames = test_frames
    requests = _requests(ds, frames)[:2]
    observed = []
    real_observe = inference.StablePoseEstimator._observe
    monkeypatch.setattr(inference, "_KERNELS_LOADED", set())
    monkeypatch.setattr(inference.StablePoseEstimator, "_observe",
                        lambda self, req: observed.append(req) or real_observe(self, req))
    first = estimator.estimate_batch(requests)
    assert len(observed) == 3 and observed[0] is requests[0]
    again = estimator.estimate_batch(requests)
    assert len(observed) == 5
    for a, b in zip(first, again, strict=True):
        assert np.array_equal(a.T_m2c, b.T_m2c)


def test_estimate_pose_returns_the_patch_poses(estimator, test_frames):
    ds, frames = test_frames
    results = estimator.estimate_batch(_requests(ds, frames))
    kept = estimator.config.max_patches
    assert any(len(est.patch_poses) > 0 for est in results)
    for est in results:
        P = len(est.patch_poses)
        assert P == min(est.n_patches, kept)    # every patch the network saw, in its order
        assert est.patch_poses.shape == (P, 4, 4) and est.patch_kinds.shape == (P,)
        assert est.patch_centers.shape == est.patch_dirs.shape == (P, 3)
        assert set(est.patch_kinds) <= {"plane", "cylinder"}
        if P:
            geometry.check_rigid(est.patch_poses)
            assert_close(np.linalg.norm(est.patch_dirs, axis=1), np.ones(P), atol=1e-6,
                         what="unit directions")
            # camera frame, in front of the camera, near the object's pose
            assert np.all(est.patch_centers[:, 2] > 0)
            assert np.all(np.linalg.norm(est.patch_centers - est.T_m2c[:3, 3], axis=1) < 0.5)


def test_estimate_pose_with_icp(estimator, test_frames):
    ds, frames = test_frames
    req = _requests(ds, frames)[0]
    obj_id = next(inst.obj_id for inst in frames[0].instances if inst.mask_visib.sum() > 300)
    est = estimator.estimate(**req, model_points=ds.model_points(obj_id, 500, 0), icp=True)
    assert est.ok and est.refined and "icp" in est.timings
    assert est.refined_from in inference.ICP_HYPOTHESES and "object" in est.head_poses
    geometry.check_rigid(est.T_m2c)


def test_icp_keeps_the_best_fitting_hypothesis(estimator, test_frames):
    """A route pose 20 cm off and an object-head pose at the truth: ICP refines both and the
    truth's refinement, which explains the crop, becomes the pose."""
    ds, frames = test_frames
    frame = frames[0]
    inst = next(i for i in frame.instances if i.mask_visib.sum() > 300)
    req = dict(depth=frame.depth, camera=frame.camera, mask=inst.mask_visib,
               object_info=ds.models_info[inst.obj_id],
               model_points=ds.model_points(inst.obj_id, 500, 0))
    sample, status = estimator._observe(req)
    assert status == inference.STATUS_OK
    far = inst.T_m2c.copy()
    far[:3, 3] += [0.2, 0.0, 0.0]
    est = estimator._refine(inference.PoseEstimate(far, inference.STATUS_OK, "stable groups",
                                                   head_poses={"object": inst.T_m2c}),
                            sample, req)
    assert est.refined_from == "object"
    assert np.linalg.norm(est.T_m2c[:3, 3] - inst.T_m2c[:3, 3]) < 0.005


def test_half_turns_flip_about_the_principal_axes_through_the_centroid():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(400, 3)) * [0.05, 0.02, 0.005] + [0.01, 0.0, 0.02]
    T = geometry.make_transform(geometry.random_rotation(rng), [0.0, 0.1, 0.6])
    turned = inference.half_turns(T, points)
    centroid = points.mean(axis=0)
    for k, T_k in enumerate(turned):
        geometry.check_rigid(T_k)
        assert np.degrees(geometry.rotation_angle(T[:3, :3], T_k[:3, :3])) == pytest.approx(180)
        # the centroid stays where T puts it; the k-th principal axis maps as under T
        assert_close(geometry.apply(T_k, centroid), geometry.apply(T, centroid), atol=1e-12,
                     what="centroid")
        axis = np.eye(3)[k]           # the points' spreads are ordered x > y > z
        moved = geometry.rotate(geometry.invert(T)[:3, :3] @ T_k[:3, :3], axis)
        assert abs(moved @ axis) > 0.99
        assert_close(geometry.compose(T_k, geometry.invert(T), T_k), T, atol=1e-9,
                     what="two half turns are none")
    with pytest.raises(ValueError, match="model_points"):
        inference.half_turns(T, points[:2])


def test_icp_on_the_object_fallback_tries_the_half_turns(estimator, test_frames):
    """An object-fallback pose turned half a turn from the truth: a half-turned start is the
    truth again, and its refinement wins."""
    ds, frames = test_frames
    frame = frames[0]
    inst = next(i for i in frame.instances if i.mask_visib.sum() > 300
                and ds.models_info[i.obj_id].get("symmetry_class", "none") == "none")
    points = ds.model_points(inst.obj_id, 500, 0)
    req = dict(depth=frame.depth, camera=frame.camera, mask=inst.mask_visib,
               object_info=ds.models_info[inst.obj_id], model_points=points)
    sample, _ = estimator._observe(req)
    flipped = inference.half_turns(inst.T_m2c, points)[0]
    est = estimator._refine(inference.PoseEstimate(flipped, inference.STATUS_OK,
                                                   "object fallback",
                                                   head_poses={"object": flipped}),
                            sample, req)
    assert est.refined_from == "half turn 1"
    assert np.linalg.norm(est.T_m2c[:3, 3] - inst.T_m2c[:3, 3]) < 0.005


def test_bad_observations_give_a_status_not_an_exception(estimator, test_frames):
    ds, frames = test_frames
    frame, inst = frames[0], frames[0].instances[0]
    info = ds.models_info[inst.obj_id]
    empty = estimator.estimate(frame.depth, frame.camera, np.zeros_like(inst.mask_visib), info)
    assert (empty.status, empty.T_m2c) == ("empty mask", None)
    assert empty.patch_poses.shape == (0, 4, 4) and empty.patch_centers.shape == (0, 3)
    nan_depth = np.full_like(frame.depth, np.nan)
    assert estimator.estimate(nan_depth, frame.camera, inst.mask_visib, info).status.startswith(
        "no valid depth")
    few = np.zeros_like(inst.mask_visib)
    few[np.nonzero(inst.mask_visib)[0][:5], np.nonzero(inst.mask_visib)[1][:5]] = True
    assert estimator.estimate(frame.depth, frame.camera, few, info).status.startswith("too few")
    # No planes or cylinders at all (random depth): the whole-object fallback still answers.
    rng = np.random.default_rng(0)
    rough = np.where(inst.mask_visib, 0.7 + rng.uniform(0, 0.02, frame.depth.shape), 0.0)
    est = estimator.estimate(rough, frame.camera, inst.mask_visib, info)
    assert est.ok and est.n_patches < 3 and est.route == "object fallback"
    with pytest.raises(ValueError, match="mask"):
        estimator.estimate(frame.depth, frame.camera, inst.mask_visib[:-1], info)


def test_malformed_requests_are_named(estimator, test_frames):
    ds, frames = test_frames
    frame, inst = frames[0], frames[0].instances[0]
    info = ds.models_info[inst.obj_id]
    mask = inst.mask_visib
    cases = [
        ((frame.depth * 1000, frame.camera, mask, info), "expected metres"),
        ((frame.depth[..., None], frame.camera, mask, info), "depth: expected an"),
        ((frame.depth, frame.camera.K, mask, info), "camera: expected a stablepose"),
        ((frame.depth, frame.camera.scaled(2), mask, info), "camera: its image"),
        ((frame.depth, frame.camera, np.where(mask, 1.0, np.nan), info), "mask: expected a"),
        ((frame.depth, frame.camera, mask * 1 + (~mask) * 2, info), "label image"),
        ((frame.depth, frame.camera, mask, {**info, "symmetry_class": "Discrete"}),
         "symmetry_class"),
    ]
    for args, message in cases:
        with pytest.raises(ValueError, match=message):
            estimator.estimate(*args)
    # A 0/255 mask (as BOP's PNGs) is a mask; a missing symmetry_class is derived.
    derived = {k: v for k, v in info.items() if k != "symmetry_class"}
    a = estimator.estimate(frame.depth, frame.camera, mask.astype(np.uint8) * 255, derived)
    b = estimator.estimate(frame.depth, frame.camera, mask, info)
    assert a.ok and np.array_equal(a.T_m2c, b.T_m2c)


def test_icp_checks_the_units_of_the_model_points(estimator, test_frames):
    ds, frames = test_frames
    frame, inst = frames[0], frames[0].instances[0]
    points = ds.model_points(inst.obj_id, 200, 0)
    with pytest.raises(ValueError, match="diameter: .* does not fit the model points"):
        estimator.estimate(frame.depth, frame.camera, inst.mask_visib,
                           ds.models_info[inst.obj_id], model_points=points * 1000, icp=True)
    # Points in metres but a metre off the object: no fit, so the network's pose stays.
    far = estimator.estimate(frame.depth, frame.camera, inst.mask_visib,
                             ds.models_info[inst.obj_id], model_points=points + [0, 0, 1.0],
                             icp=True)
    plain = estimator.estimate(frame.depth, frame.camera, inst.mask_visib,
                               ds.models_info[inst.obj_id])
    assert not far.refined and far.refined_from == ""
    assert np.array_equal(far.T_m2c, plain.T_m2c)


@pytest.mark.parametrize("method", ["pointnet2", "pointnet2_sym"])
def test_pointnet2_baseline_always_takes_the_object_route(tiny_dataset, test_frames, tmp_path,
                                                          method):
    from stablepose.train import default_config, train

    run = tmp_path / "pn2"
    train(tiny_dataset, run, default_config("tiny", epochs=1, method=method),
          progress=False)
    ds, frames = test_frames
    results = inference.StablePoseEstimator(run).estimate_batch(_requests(ds, frames))
    assert {r.route for r in results} == {"object fallback"}
    assert all(r.patch_poses.shape == (0, 4, 4) and len(r.patch_kinds) == 0 for r in results)
    assert all(r.n_patches == 0 and len(r.group_poses) == 0 for r in results)   # object cloud only
    # Without patches nothing says which DoFs are free: not assessed, not flagged.
    assert all(r.free_dofs is None and not r.under_determined for r in results)


def test_one_patch_groups_are_averaged_with_uniform_weights(tiny_dataset, test_frames, tmp_path):
    """The one-patch ablation on objects capped at two patches: each such object is estimated
    from its two 1-patch groups by the group head, weights 1 (the paper's "uniform weights"),
    not by the fewer-than-three-patches fallback."""
    from stablepose.train import default_config, train

    run = tmp_path / "one_patch"
    train(tiny_dataset, run, default_config("tiny", epochs=1, group_size=1, max_patches=2),
          progress=False)
    ds, frames = test_frames
    results = inference.StablePoseEstimator(run).estimate_batch(_requests(ds, frames))
    two = [r for r in results if r.n_patches >= 2]
    assert two, "expected objects with at least two patches in the tiny test frames"
    for r in two:
        assert r.route == "stable groups"
        assert np.array_equal(r.group_weights, np.ones(2)) and r.group_poses.shape == (2, 4, 4)


def test_an_object_with_more_symmetries_than_the_heads_serve_is_estimated(estimator, test_frames):
    """A test object whose symmetry set exceeds the heads' slots (no training crop showed
    one) gets a pose: inference reads hypothesis 0 and reconciles with every symmetry."""
    from stablepose.geometry import make_transform, rotation_about_axis

    ds, frames = test_frames
    frame, inst = frames[0], frames[0].instances[0]
    slots = estimator.net.profile.n_hypotheses
    turns = [make_transform(rotation_about_axis([0, 0, 1.0], 2 * np.pi * k / (slots + 4)),
                            np.zeros(3)) for k in range(1, slots + 4)]
    info = {**ds.models_info[inst.obj_id], "symmetries_discrete": turns,
            "symmetries_continuous": [], "symmetry_class": "discrete"}
    est = estimator.estimate(frame.depth, frame.camera, inst.mask_visib, info)
    assert est.ok and est.T_m2c is not None


# --------------------------------------------------------------- hostile input (issue 22)

def test_bool_depth_and_incomplete_requests_are_refused(estimator, test_frames):
    ds, frames = test_frames
    frame, inst = frames[0], frames[0].instances[0]
    info = ds.models_info[inst.obj_id]
    with pytest.raises(ValueError, match="depth: expected depths in metres .* dtype bool"):
        estimator.estimate(frame.depth > 0, frame.camera, inst.mask_visib, info)
    request = dict(depth=frame.depth, camera=frame.camera, mask=inst.mask_visib)
    with pytest.raises(ValueError, match="request: missing object_info"):
        estimator.estimate_batch([request])


def _plane_patch(origin, u, v, n_side: int = 12):
    """A square plane patch of n_side^2 points spanned by u, v (metres) from origin."""
    from stablepose.patches import Patch

    s = np.linspace(0.0, 1.0, n_side)
    points = (np.asarray(origin) + s[:, None, None] * np.asarray(u)
              + s[None, :, None] * np.asarray(v)).reshape(-1, 3)
    normal = np.cross(u, v) / np.linalg.norm(np.cross(u, v))
    return Patch("plane", np.arange(len(points)), points, np.tile(normal, (len(points), 1)),
                 0.0, normal=normal, offset=float(normal @ np.asarray(origin)))


def test_observed_free_dofs_counts_what_the_patches_leave_free():
    corner = np.array([0.0, 0.0, 0.7])
    x, y, z = np.eye(3) * 0.05
    planes = [_plane_patch(corner, x, y), _plane_patch(corner, y, z), _plane_patch(corner, z, x)]
    assert inference.observed_free_dofs([]) == 6
    assert inference.observed_free_dofs(planes[:1]) == 3     # two slides, turn about the normal
    assert inference.observed_free_dofs(planes[:2]) == 1     # the slide along the shared edge
    assert inference.observed_free_dofs(planes) == 0


def test_an_object_showing_one_plane_is_flagged_under_determined(estimator, test_frames):
    """The documented fallback answers with status ok; the flag says the pose is a guess."""
    ds, frames = test_frames
    frame, inst = frames[0], frames[0].instances[0]
    mask = np.zeros(frame.depth.shape, bool)
    mask[60:110, 80:140] = True
    flat = np.where(mask, 0.7, 0.0)
    est = estimator.estimate(flat, frame.camera, mask, ds.models_info[inst.obj_id])
    assert est.ok and est.n_patches == 1
    assert est.free_dofs == 3 and est.under_determined
    # A continuous symmetry makes the turn about its axis irrelevant: one free DoF allowed.
    requests = _requests(ds, frames)
    for e, r in zip(estimator.estimate_batch(requests), requests, strict=True):
        allowed = 1 if r["object_info"]["symmetry_class"] == "continuous" else 0
        assert e.under_determined == (e.free_dofs > allowed)
