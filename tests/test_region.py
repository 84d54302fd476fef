"""The region agreement of a silhouette with a photo's colours, on drawn shapes."""

import cv2
import numpy as np

from rgb2cad.geometry.region import colour_bins, region_agreement


def _disc(centre=(64, 64), radius=30, size=128) -> np.ndarray:
    mask = np.zeros((size, size), np.uint8)
    cv2.circle(mask, centre, radius, 1, -1)
    return mask.astype(bool)


def _photo(mask: np.ndarray, seed: int = 0) -> np.ndarray:
    """A two-colour noise object on a noisy background of two other colours."""
    rng = np.random.default_rng(seed)
    pick = rng.uniform(size=mask.shape) < 0.5
    obj = np.where(pick[..., None], [200, 40, 40], [230, 120, 30])
    back = np.where(pick[..., None], [30, 90, 200], [40, 160, 90])
    return np.where(mask[..., None], obj, back).astype(np.uint8)


def test_colour_bins_quantise_each_channel():
    rgb = np.array([[[0, 0, 0], [255, 255, 255], [16, 32, 255]]], np.uint8)
    assert colour_bins(rgb).tolist() == [[0, 16 ** 3 - 1, (1 * 16 + 2) * 16 + 15]]


def test_the_true_silhouette_splits_the_colours_cleanly():
    truth = _disc()
    bins = colour_bins(_photo(truth))
    assert region_agreement(bins, truth) > 0.99


def test_a_shifted_or_wrong_silhouette_splits_them_less():
    truth = _disc()
    bins = colour_bins(_photo(truth))
    right = region_agreement(bins, truth)
    shifted = region_agreement(bins, _disc(centre=(79, 64)))
    elsewhere = region_agreement(bins, _disc(centre=(64, 64), radius=12))
    assert right > shifted + 0.1
    assert right > elsewhere + 0.2
    # A rim lying wholly in the object (a smaller concentric disc) splits nothing.
    assert abs(elsewhere - 0.5) < 0.1


def test_a_flat_photo_gives_no_split_and_an_empty_mask_nothing():
    bins = colour_bins(np.full((64, 64, 3), 128, np.uint8))
    assert abs(region_agreement(bins, _disc((32, 32), 10, 64)) - 0.5) < 1e-9
    assert region_agreement(bins, np.zeros((64, 64), bool)) == 0.0


def test_a_silhouette_at_the_border_counts_outside_as_background():
    truth = _disc(centre=(5, 64), radius=30)
    bins = colour_bins(_photo(truth))
    assert region_agreement(bins, truth) > 0.99


def test_leave_one_out_puts_pure_noise_at_chance_and_keeps_a_real_split():
    rng = np.random.default_rng(1)
    noise = colour_bins(rng.integers(0, 256, (128, 128, 3), dtype=np.uint8))
    disc = _disc()
    # Counting each pixel in its own histogram, colours seen once look like their own side.
    assert region_agreement(noise, disc, 3) > 0.8
    assert abs(region_agreement(noise, disc, 3, leave_one_out=True) - 0.5) < 0.02
    bins = colour_bins(_photo(disc))
    assert region_agreement(bins, disc, 3, leave_one_out=True) > 0.99


def _opencv_region(bins: np.ndarray, mask: np.ndarray, band_px: int, own: bool) -> float:
    """region_agreement's score with its bands from OpenCV's erosion (outside the window
    counting empty) and dilation, in the window band_px + 1 beyond the silhouette's box."""
    from rgb2cad.geometry.region_kernels import band_agreement

    ys, xs = np.nonzero(mask)
    if len(ys) < 10:
        return 0.0
    h, w = mask.shape
    y0, y1 = max(ys.min() - band_px - 1, 0), min(ys.max() + band_px + 2, h)
    x0, x1 = max(xs.min() - band_px - 1, 0), min(xs.max() + band_px + 2, w)
    m = np.ascontiguousarray(mask[y0:y1, x0:x1], dtype=np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * band_px + 1, 2 * band_px + 1))
    inside = m.astype(bool)
    inner = inside & ~cv2.erode(m, kernel, borderType=cv2.BORDER_CONSTANT,
                                borderValue=0).astype(bool)
    outer = cv2.dilate(m, kernel).astype(bool) & ~inside
    return float(band_agreement(np.ascontiguousarray(bins[y0:y1, x0:x1]), inner,
                                inner | outer, 16 ** 3, float(own)))


def test_the_compiled_rim_matches_opencvs_morphology_at_every_band_and_border():
    """region_agreement's compiled bands (region_kernels.rim_agreement) equal those of
    OpenCV's erosion and dilation, on discs and ellipses cut by the image's border and
    speckled with holes, for bands 0 to 5."""
    import pytest

    from rgb2cad.geometry.region import element_spans

    rng = np.random.default_rng(5)
    rows, cols = np.mgrid[:96, :96]
    for trial in range(60):
        cy, cx = rng.uniform(-10, 106, 2)
        a, b = rng.uniform(2, 40, 2)
        mask = ((rows - cy) / a) ** 2 + ((cols - cx) / b) ** 2 < 1
        mask ^= rng.uniform(size=mask.shape) < 0.03 * (trial % 2)
        bins = colour_bins(_photo(mask, trial))
        band = int(rng.integers(0, 6))
        for own in (False, True):
            assert region_agreement(bins, mask, band, leave_one_out=own) == _opencv_region(
                bins, mask, band, own)
    with pytest.raises(ValueError, match="one run"):
        element_spans(np.array([[1, 0, 1], [1, 1, 1], [0, 1, 0]], np.uint8))


def test_the_rim_within_a_given_box_is_the_rim():
    """rim_agreement_in_box with the silhouette's box, or any box that holds it, equals
    rim_agreement (which finds the box by a scan), bit for bit; an empty box scores 0."""
    from rgb2cad.geometry.region import band_spans
    from rgb2cad.geometry.region_kernels import mask_box, rim_agreement, rim_agreement_in_box

    rng = np.random.default_rng(8)
    rows, cols = np.mgrid[:64, :64]
    for trial in range(30):
        cy, cx = rng.uniform(-5, 69, 2)
        a, b = rng.uniform(1, 25, 2)
        mask = (((rows - cy) / a) ** 2 + ((cols - cx) / b) ** 2 < 1).astype(np.uint8)
        bins = colour_bins(_photo(mask.astype(bool), trial))
        band = int(rng.integers(0, 5))
        spans = band_spans(band)
        expected = rim_agreement(bins, mask, band, spans, 16 ** 3, 0.0)
        count, y0, y1, x0, x1 = mask_box(mask)
        if count == 0:
            continue
        grow = int(rng.integers(0, 4))
        for box in ((y0, y1, x0, x1), (max(y0 - grow, 0), min(y1 + grow, 63),
                                       max(x0 - grow, 0), min(x1 + grow, 63))):
            assert rim_agreement_in_box(bins, mask, *box, band, spans, 16 ** 3,
                                        0.0) == expected
    empty = np.zeros((64, 64), np.uint8)
    assert rim_agreement_in_box(bins, empty, 64, -1, 64, -1, 3, band_spans(3), 16 ** 3,
                                0.0) == 0.0
