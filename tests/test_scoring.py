"""The scores of poses (silhouette fit, descriptor fit, edges, region), the pose search and
the edge templates on pictures of the built-in chair, against known answers."""

import numpy as np
import pytest

from rgb2cad.cache.repository import read_repository

K_256 = np.array([[300.0, 0, 127.5], [0, 300.0, 127.5], [0, 0, 1]])


def _mask_of(repo, cam_from_obj: np.ndarray) -> np.ndarray:
    """(16, 16) a keypoint map that covers the model's silhouette at a pose exactly."""
    from rgb2cad.geometry.silhouette import silhouette_cells

    return silhouette_cells(repo.outline_vertices, repo.outline_faces, K_256, cam_from_obj,
                            256, 16)


def _chair_turned(repo_path, azimuth: float, elevation: float, turn_deg):
    """The chair's repository, a pose looking at its centre from (azimuth, elevation) at 2.5
    times its size, and that pose turned by turn_deg (3,) about the camera's axes through
    the centre."""
    import cv2

    from rgb2cad.geometry.pose_search import turned_about
    from rgb2cad.geometry.viewpoint import look_at_pose
    from rgb2cad.pipeline.estimate.outline import outline_centre

    chair = read_repository(repo_path)["chair"]
    centre = outline_centre(chair)
    pose = look_at_pose(centre, 2.5 * chair.size, azimuth, elevation, 0.0, chair.up_axis)
    return chair, pose, turned_about(pose, centre, cv2.Rodrigues(np.radians(turn_deg))[0])


def test_verification_prefers_the_hypothesis_whose_silhouette_fits(repo):
    """Two match hypotheses of the chair: exact matches at the true pose (20), and more (30)
    that are exact at a pose turned by 90 degrees. The most inliers would pick the wrong pose;
    the silhouette against a keypoint map that covers the object at the true pose picks the
    right one."""
    from rgb2cad.geometry.camera import project
    from rgb2cad.geometry.viewpoint import geodesic_distance, look_at_pose
    from rgb2cad.pipeline.estimate import EstimateConfig, PhotoFeatures
    from rgb2cad.pipeline.estimate.solve import solve_hypotheses

    chair = read_repository(repo)["chair"]
    K = K_256
    centre = chair.outline_vertices.mean(axis=0)
    true_pose = look_at_pose(centre, 2.5 * chair.size, 0.3, 0.4, 0.0, chair.up_axis)
    wrong_pose = look_at_pose(centre, 2.5 * chair.size, 0.3 + np.pi / 2, 0.4, 0.0,
                              chair.up_axis)
    points = chair.xyz[:30]
    pix_true, pix_wrong = project(K, true_pose, points[:20]), project(K, wrong_pose, points)
    prob_map = _mask_of(chair, true_pose)
    features = PhotoFeatures(np.r_[pix_true, pix_wrong], np.zeros((50, 4)), np.ones(50),
                             np.zeros(4), 16.0, 0.0, prob_map, K, 256)
    hypotheses = [(np.arange(20), np.arange(20)), (np.arange(20, 50), np.arange(30))]
    for verify, expected in ((False, wrong_pose), (True, true_pose)):
        config = EstimateConfig().replace(verify__enabled=verify)
        out = solve_hypotheses(features, chair, hypotheses, K, config)
        assert out.ok
        assert geodesic_distance(out.cam_from_obj[:3, :3], expected[:3, :3]) < 1e-3


def test_the_pose_search_corrects_a_hypothesis_20_degrees_off(repo):
    """The only PnP hypothesis is exact at a pose 20 degrees from the true one; with a keypoint
    map that covers the object at the true pose, the search (from the hypothesis and from the
    repository views placed on the map) ends within a few degrees of it. Without the search
    the hypothesis stands."""
    from rgb2cad.geometry.camera import project
    from rgb2cad.geometry.viewpoint import geodesic_distance
    from rgb2cad.pipeline.estimate import EstimateConfig, PhotoFeatures
    from rgb2cad.pipeline.estimate.solve import solve_hypotheses

    chair, true_pose, start = _chair_turned(repo, 0.3, 0.4, [0.0, 20.0, 0.0])
    K = K_256
    points = chair.xyz[:30]
    prob_map = _mask_of(chair, true_pose)
    features = PhotoFeatures(project(K, start, points), np.zeros((30, 4)), np.ones(30),
                             np.zeros(4), 16.0, 0.0, prob_map, K, 256)
    hypotheses = [(np.arange(30), np.arange(30))]
    searched = solve_hypotheses(features, chair, hypotheses, K, EstimateConfig())
    plain = solve_hypotheses(features, chair, hypotheses, K,
                             EstimateConfig().replace(search__candidates=0))
    assert geodesic_distance(plain.cam_from_obj[:3, :3], start[:3, :3]) < 1e-3
    assert plain.inliers == 30
    assert searched.ok and searched.fit > plain.fit
    assert geodesic_distance(searched.cam_from_obj[:3, :3], true_pose[:3, :3]) \
        < np.radians(6)
    # The searched pose counts as inliers the matches it reprojects within the threshold.
    assert 0 <= searched.inliers <= searched.matches == 30


def test_what_the_scores_share_is_computed_once_however_many_threads_ask():
    """PhotoFeatures.cached: searches in several threads asking at once for what their scores
    share get the one value that one of them computed."""
    import threading
    import time

    from rgb2cad.pipeline.estimate import PhotoFeatures

    features = PhotoFeatures(np.zeros((0, 2)), np.zeros((0, 4)), np.zeros(0), np.zeros(4),
                             16.0, 0.0)
    computed, got = [], []
    start = threading.Barrier(4)

    def compute():
        computed.append(1)
        time.sleep(0.05)  # long enough for every thread to ask meanwhile
        return len(computed)

    def ask():
        start.wait()
        got.append(features.cached("similarities", compute))

    threads = [threading.Thread(target=ask) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert computed == [1] and got == [1, 1, 1, 1]
    assert features.cached("similarities", compute) == 1 and computed == [1]


def test_descriptor_fit_is_one_where_the_photo_shows_the_models_descriptors(repo):
    """A descriptor map holding, in each cell, the descriptor of the repository keypoint that
    projects there at the true pose fits that pose exactly, and a pose turned away badly."""
    import dataclasses

    from rgb2cad.geometry.viewpoint import look_at_pose
    from rgb2cad.pipeline.estimate import PhotoFeatures
    from rgb2cad.pipeline.estimate.scoring import descriptor_fit

    chair = read_repository(repo)["chair"]
    view = int(np.argmax(np.bincount(chair.view)))  # the view with the most keypoints
    pose = chair.view_cam_from_obj[view]
    # The repository view's camera, scaled to a 256 px input: 16 x 16 cells of 16 px.
    scale = 256 / (2 * (chair.view_K[0, 2] + 0.5))
    K = np.diag([scale, scale, 1.0]) @ chair.view_K
    K[:2, 2] = (chair.view_K[:2, 2] + 0.5) * scale - 0.5
    sel = np.flatnonzero(chair.view == view)
    points = chair.xyz[sel] @ pose[:3, :3].T + pose[:3, 3]
    uv = points @ K.T
    cells = np.floor(uv[:, :2] / uv[:, 2:] / 16).astype(int)
    # One keypoint per cell, so that each cell holds exactly its keypoint's descriptor.
    _, first = np.unique(cells[:, 1] * 16 + cells[:, 0], return_index=True)
    keep = np.ones(len(chair.view), bool)
    keep[sel] = False
    keep[sel[first]] = True
    chair = dataclasses.replace(chair, descriptors=chair.descriptors[keep],
                                xyz=chair.xyz[keep], view=chair.view[keep],
                                score=chair.score[keep])
    desc_map = np.zeros((16, 16, chair.descriptors.shape[1]), np.float32)
    desc_map[cells[first, 1], cells[first, 0]] = chair.descriptors[chair.view == view]
    features = PhotoFeatures(np.zeros((0, 2)), np.zeros((0, 4)), np.zeros(0), np.zeros(4),
                             16.0, 0.0, None, K, 256, desc_map)
    assert len(first) >= 3
    assert abs(descriptor_fit(features, chair, pose) - 1.0) < 1e-3  # float16 storage
    # The similarities are computed as the fit asks: the entries it read equal the whole
    # product's, the others are not computed, and reading them again scores the same.
    from rgb2cad.pipeline.estimate.scoring import descriptor_arguments

    arguments = descriptor_arguments(features, chair)
    cells_desc, keypoint_desc, similarity = arguments[4:7]
    done = np.isfinite(similarity)
    whole = cells_desc.astype(np.float64) @ keypoint_desc.astype(np.float64).T
    assert 3 <= done.sum() < done.size
    np.testing.assert_allclose(similarity[done], whole[done], rtol=1e-12, atol=1e-12)
    assert descriptor_fit(features, chair, pose) == descriptor_fit(features, chair, pose)
    centre = chair.outline_vertices.mean(axis=0)
    turned = look_at_pose(centre, float(np.linalg.norm(pose[:3, 3])), 2.0, -0.5, 0.0,
                          chair.up_axis)
    assert descriptor_fit(features, chair, turned) < 0.5
    # A view at the same pose without keypoints (a thin part seen end-on leaves none) is
    # passed over for the nearest view that has them, instead of scoring the pose 0.
    with_empty = dataclasses.replace(
        chair, view=chair.view + 1,
        view_cam_from_obj=np.concatenate([pose[None], chair.view_cam_from_obj]))
    features.score_cache.clear()
    assert abs(descriptor_fit(features, with_empty, pose) - 1.0) < 1e-3


def test_edge_templates_find_a_photo_turned_far_about_the_optical_axis(repo):
    """A picture of the chair turned by 150 degrees about the optical axis and no match
    hypothesis at all: the placed repository views are upright and the searches cannot turn
    that far, so without templates the pose stays wrong; the edge templates find it."""
    from drawing import flat_shaded

    from rgb2cad.geometry.viewpoint import geodesic_distance
    from rgb2cad.pipeline.estimate import EstimateConfig, PhotoFeatures
    from rgb2cad.pipeline.estimate.solve import solve_hypotheses

    chair, _, true_pose = _chair_turned(repo, 0.7, 0.35, [0.0, 0.0, 150.0])
    K = K_256
    photo = flat_shaded(chair.outline_vertices, chair.outline_faces, true_pose, K, 256)
    ys, xs = np.nonzero(photo[..., 0] > 20)
    prob_map = _mask_of(chair, true_pose)
    features = PhotoFeatures(np.zeros((0, 2)), np.zeros((0, 4)), np.zeros(0), np.zeros(4),
                             16.0, 0.0, prob_map, K, 256, crop=photo,
                             box=(xs.min(), ys.min(), xs.max(), ys.max()))
    errors = {}
    for count in (0, 8):
        config = EstimateConfig().replace(templates__candidates=count)
        out = solve_hypotheses(features, chair, [], K, config)
        assert out.ok
        errors[count] = np.degrees(geodesic_distance(out.cam_from_obj[:3, :3],
                                                     true_pose[:3, :3]))
    assert errors[0] > 30.0 and errors[8] < 8.0
    # Without the object's box there are no templates.
    features.box = None
    out = solve_hypotheses(features, chair, [], K, EstimateConfig())
    assert np.degrees(geodesic_distance(out.cam_from_obj[:3, :3], true_pose[:3, :3])) > 30


def _shaded_chair(repo):
    """(chair, true pose, PhotoFeatures of its flat-shaded picture turned 20 degrees about
    the optical axis, the fits' repository, its edges) with the default settings."""
    from drawing import flat_shaded

    from rgb2cad.pipeline.estimate import EstimateConfig, PhotoFeatures
    from rgb2cad.pipeline.estimate.outline import OutlineCache

    chair, _, true_pose = _chair_turned(repo, 0.7, 0.35, [0.0, 0.0, 20.0])
    photo = flat_shaded(chair.outline_vertices, chair.outline_faces, true_pose, K_256, 256)
    ys, xs = np.nonzero(photo[..., 0] > 20)
    features = PhotoFeatures(np.zeros((0, 2)), np.zeros((0, 4)), np.zeros(0), np.zeros(4),
                             16.0, 0.0, _mask_of(chair, true_pose), K_256, 256, crop=photo,
                             box=(xs.min(), ys.min(), xs.max(), ys.max()))
    config = EstimateConfig()
    outlines = OutlineCache()
    fit = outlines.fit_repository(chair, config.verify.fit_faces)
    edges = outlines.edges(chair, config.edges.faces, config.verify.fit_faces,
                           config.edges.crease_deg)
    return chair, true_pose, features, fit, edges


def test_the_compiled_edge_score_and_the_threads_change_nothing(repo):
    """The edge search's score as one compiled call (score_kernels.edge_pose_score) equals
    the Python functions it stands for (the edges' evidence, the silhouette's fit, the
    region agreement) pose by pose, the searches shared among two threads end where one
    thread's do, and EdgeConfig.starts above the starts' count searches them all, as 0
    does."""
    from rgb2cad.geometry.edges import chance_agreement, edge_evidence
    from rgb2cad.geometry.pose_search import moved_pose
    from rgb2cad.pipeline.estimate import EstimateConfig, scoring
    from rgb2cad.pipeline.estimate.solve import solve_hypotheses

    chair, true_pose, features, fit, edges = _shaded_chair(repo)
    K, config = K_256, EstimateConfig()
    tau = config.edges.tau_px[1]
    compiled = scoring.edge_scorer(features, fit, edges, config, tau)
    chance = chance_agreement(features.edge_field, tau)
    rng = np.random.default_rng(3)
    poses = [true_pose] + [moved_pose(true_pose, chair.xyz.mean(axis=0), int(rng.integers(6)),
                                      rng.normal(0.0, 0.2), rng.normal(0.0, 0.05))
                           for _ in range(12)]
    scores = []
    for pose in poses:
        llr = edge_evidence(features.edge_field, edges, K, pose, scoring.hidden_edge_depth(fit),
                            tau, chance, scoring._evidence_norm(features), *config.edges.show)
        raster = scoring.fit_raster(features, fit, pose)
        expected = (0.5 * (1.0 + np.tanh(0.5 * llr))
                    * scoring.pose_fit(features, fit, pose, raster) ** config.edges.fit_power
                    * scoring.region_fit(features, fit, pose, config, raster))
        scores.append(compiled(pose))
        assert scores[-1] == pytest.approx(expected, rel=1e-12, abs=1e-15)
        # The fits without a raster are one compiled call, with the same values.
        assert scoring.pose_fit(features, fit, pose) == scoring.pose_fit(features, fit, pose,
                                                                         raster)
        assert scoring.region_fit(features, fit, pose, config) == scoring.region_fit(
            features, fit, pose, config, raster)
    assert scores[0] > 0.5 and min(scores) < 0.5 * scores[0]
    one = solve_hypotheses(features, chair, [], K, config.replace(search__threads=1))
    two = solve_hypotheses(features, chair, [], K, config.replace(search__threads=2))
    assert np.array_equal(one.cam_from_obj, two.cam_from_obj) and one.score == two.score
    # Every start searched, whether by 0 or by a count above the starts' (11 at most).
    every = [solve_hypotheses(features, chair, [], K, config.replace(edges__starts=n))
             for n in (0, 100)]
    assert np.array_equal(every[0].cam_from_obj, every[1].cam_from_obj)


def test_the_compiled_searches_move_as_the_python_search_does(repo):
    """The pattern search of the edge score and of the fit as one compiled call each
    (geometry.search_kernels) scores the poses that geometry.pose_search.local_search scores
    stepping from Python with the same score, and ends where it does, bit for bit; the
    fit's compiled score is pose_fit's."""
    from rgb2cad.geometry.pose_search import CompiledScore, local_search, moved_pose
    from rgb2cad.geometry.viewpoint import geodesic_distance
    from rgb2cad.pipeline.estimate import EstimateConfig, scoring

    chair, true_pose, features, fit, edges = _shaded_chair(repo)
    config = EstimateConfig()
    centre = chair.xyz.mean(axis=0)
    rng = np.random.default_rng(5)
    starts = [moved_pose(true_pose, centre, move, rng.normal(0.0, 0.15), rng.normal(0.0, 0.04))
              for move in range(6)]
    fit_score = scoring.fit_scorer(features, fit)
    for score in (scoring.edge_scorer(features, fit, edges, config, config.edges.tau_px[0]),
                  fit_score):
        assert isinstance(score, CompiledScore)
        for start, evaluations in zip(starts, (20, 60, 7, 40, 60, 1), strict=True):
            searched = local_search(score, start, centre, evaluations)
            # A plain callable: the search steps from Python, score by score.
            reference = local_search(lambda pose, score=score: score(pose), start, centre,
                                     evaluations)
            assert np.array_equal(searched[0], reference[0])
            assert searched[1:] == reference[1:] and searched[2] <= evaluations
    assert fit_score(starts[0]) == scoring.pose_fit(features, fit, starts[0])
    # A search climbs: the sharp stage's steps from 8 degrees off end nearer the truth.
    sharp = scoring.edge_scorer(features, fit, edges, config, config.edges.tau_px[1])
    start = moved_pose(true_pose, centre, 1, np.radians(8.0), 0.0)
    pose, value, _ = local_search(sharp, start, centre, 60, np.radians(5.0), 0.01)
    assert value > sharp(start)
    assert geodesic_distance(pose[:3, :3], true_pose[:3, :3]) < np.radians(4.0)


def test_only_the_starts_and_results_near_the_best_are_searched_further():
    """search.within_share keeps the (pose, score) pairs within a share of the best score,
    in their order; share 0 keeps all, and the default shares are those the docs give."""
    from rgb2cad.pipeline.estimate.config import EdgeConfig
    from rgb2cad.pipeline.estimate.search import within_share

    pairs = [(np.eye(4) * k, score) for k, score in enumerate([0.5, 0.8, 0.79, 1.0, 0.0])]
    kept = within_share(pairs, 0.8)
    assert [score for _, score in kept] == [0.8, 1.0]
    assert kept[0][0] is pairs[1][0]
    assert len(within_share(pairs, 0.0)) == 5 and within_share([], 0.9) == []
    assert [s for _, s in within_share([(np.eye(4), 0.0), (np.eye(4), 0.0)], 0.8)] == [0, 0]
    assert (EdgeConfig().start_share, EdgeConfig().refine_share) == (0.8, 0.85)


def test_the_shading_picks_the_rotation_and_the_edges_place_it():
    """search.basin_winner: where the best shaded result turns within the basin of the
    edges' best, the edges' pose leads with the best shaded score; a result turned further
    wins as it is."""
    import cv2

    from rgb2cad.pipeline.estimate.search import Candidate, basin_winner

    def posed(angle_deg: float, depth: float) -> np.ndarray:
        pose = np.eye(4)
        pose[:3, :3] = cv2.Rodrigues(np.array([0.0, np.radians(angle_deg), 0.0]))[0]
        pose[2, 3] = depth
        return pose

    edges_best, near, far = posed(0, 1.0), posed(10, 1.05), posed(90, 1.0)
    results = [Candidate(edges_best, 0.9), Candidate(near, 0.8), Candidate(far, 0.7)]
    out = basin_winner(results, [(near, 0.6), (edges_best, 0.5), (far, 0.4)], np.radians(20))
    assert out[0].cam_from_obj is edges_best and out[0].fit == 0.6
    out = basin_winner(results, [(far, 0.7), (edges_best, 0.5)], np.radians(20))
    assert out[0].cam_from_obj is far and out[0].fit == 0.7
    assert basin_winner([], [], 0.3) == []
