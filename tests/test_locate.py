"""Locating the object in a photo without a box: known answers."""

import cv2
import numpy as np

from rgb2cad.geometry.crop import crop_matrix
from rgb2cad.pipeline.estimate.locate import grabcut_box, keypoint_map_box


def _map_with_blobs() -> np.ndarray:
    prob = np.zeros((16, 16))
    prob[4:8, 5:10] = 0.9  # the object: rows 4-7, columns 5-9
    prob[12, 1] = 0.8  # a stray cell elsewhere
    prob[0, 15] = 0.4  # below the threshold
    return prob


def test_keypoint_map_box_maps_the_largest_blob_back_to_the_image():
    # A 256 px image seen whole at 256 px: the input is the image, a cell 16 px.
    crop_from_image = crop_matrix(256, 256, None, 256, 2.0)
    assert np.allclose(crop_from_image, np.eye(3))
    box = keypoint_map_box(_map_with_blobs(), crop_from_image, 256)
    assert np.allclose(box, (5 * 16 - 0.5, 4 * 16 - 0.5, 10 * 16 - 0.5, 8 * 16 - 0.5))
    # A 512 px image: every input pixel covers two image pixels.
    box = keypoint_map_box(_map_with_blobs(), crop_matrix(512, 512, None, 256, 2.0), 256)
    assert np.allclose(box, (159.5, 127.5, 319.5, 255.5))
    assert keypoint_map_box(np.full((16, 16), 0.3), np.eye(3), 256) is None


def test_grabcut_tightens_a_coarse_box_to_the_object():
    rng = np.random.default_rng(0)
    image = rng.integers(60, 200, (240, 320, 3), dtype=np.uint8)  # a busy background
    image = cv2.GaussianBlur(image, (0, 0), 2.0)
    cv2.circle(image, (150, 120), 40, (230, 40, 30), -1)  # the object: x 110-190, y 80-160
    cv2.rectangle(image, (10, 10), (40, 40), (230, 40, 30), -1)  # clutter outside the box
    x0, y0, x1, y1 = grabcut_box(image, (95.0, 70.0, 200.0, 175.0))
    assert max(abs(x0 - 110), abs(y0 - 80), abs(x1 - 190), abs(y1 - 160)) <= 2
    # The same box again (GrabCut's colour models are seeded).
    assert grabcut_box(image, (95.0, 70.0, 200.0, 175.0)) == (x0, y0, x1, y1)
    # A box too small to cut is returned as it is.
    assert grabcut_box(image, (5.0, 5.0, 6.0, 6.0)) == (5.0, 5.0, 6.0, 6.0)


def test_grabcut_on_a_large_photo_works_on_a_reduced_copy_and_maps_back():
    # The scene above at 8x (2560 x 1920): GrabCut sees it at 1024 px, and the box it finds
    # comes back in the large photo's pixels, within a reduced pixel (2.5 px) and the blur.
    rng = np.random.default_rng(0)
    small = cv2.GaussianBlur(rng.integers(60, 200, (240, 320, 3), dtype=np.uint8), (0, 0), 2.0)
    image = cv2.resize(small, (2560, 1920), interpolation=cv2.INTER_NEAREST)
    cv2.circle(image, (1200, 960), 320, (230, 40, 30), -1)  # x 880-1520, y 640-1280
    x0, y0, x1, y1 = grabcut_box(image, (760.0, 560.0, 1600.0, 1400.0))
    assert max(abs(x0 - 880), abs(y0 - 640), abs(x1 - 1520), abs(y1 - 1280)) <= 12


def test_a_detectors_mask_steers_the_fits_map_and_the_keypoints(tiny_run):
    """With a mask the fits' map is its share of each cell (blend, weight 1) and only
    keypoints on it, grown by a cell, are kept (keypoints_inside); by default the map is
    the larger of the two maps; weight 0 is the estimate without a mask."""
    import numpy as np

    from rgb2cad.model.checkpoint import load_model
    from rgb2cad.pipeline.estimate import EstimateConfig, photo_features
    from rgb2cad.pipeline.estimate.features import mask_coverage

    model = load_model(tiny_run)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    mask = np.zeros((240, 320), bool)
    mask[100:140, 120:200] = True
    box = (120, 100, 199, 139)
    config = EstimateConfig().replace(size=128)
    plain = photo_features(model, image, K, box, config)
    masked = photo_features(model, image, K, box, config.replace(
        mask__combine="blend", mask__keypoints_inside=True), mask)
    crop_from_image = masked.K_crop @ np.linalg.inv(K)
    coverage = mask_coverage(mask, crop_from_image, 128, plain.prob_map.shape[0])
    assert np.allclose(masked.prob_map, coverage) and not np.allclose(plain.prob_map, coverage)
    uv = (crop_from_image @ np.c_[masked.pixels, np.ones(len(masked.pixels))].T)[:2].T
    cells = (uv // (128 // coverage.shape[0])).astype(int)
    grown = np.zeros_like(coverage, bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            grown |= np.roll(np.roll(coverage > 0, dy, 0), dx, 1)
    assert len(cells) > 0 and grown[cells[:, 1], cells[:, 0]].all()
    default = photo_features(model, image, K, box, config, mask)
    assert np.allclose(default.prob_map, np.maximum(coverage, plain.prob_map))
    assert np.array_equal(default.pixels, plain.pixels)
    off = photo_features(model, image, K, box, config.replace(mask__weight=0.0), mask)
    assert np.array_equal(off.prob_map, plain.prob_map)
    assert np.array_equal(off.pixels, plain.pixels)
