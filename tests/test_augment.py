"""Augmentations move the labels exactly as they move the pixels."""

from __future__ import annotations

import numpy as np
import pytest

from gatenav.perception.offline import augment as A

H = W = 160
CORNERS = np.array([[40.3, 35.7], [44.6, 120.2], [118.1, 124.9], [121.4, 38.2]])  # TL, BL, BR, TR
VIS = np.ones(4, dtype=bool)


def dot_image(u, v, sigma=1.5, amp=200.0):
    """A Gaussian dot centred at (u, v) (integer = pixel centre)."""
    vv, uu = np.mgrid[0:H, 0:W]
    return np.clip(np.rint(amp * np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2 * sigma**2))), 0, 255).astype(np.uint8)


def centroid(img, near, r=6):
    u0, v0 = int(round(near[0])), int(round(near[1]))
    win = img[max(0, v0 - r) : v0 + r + 1, max(0, u0 - r) : u0 + r + 1].astype(float)
    vv, uu = np.mgrid[max(0, v0 - r) : v0 + r + 1, max(0, u0 - r) : u0 + r + 1]
    win = win[: vv.shape[0], : uu.shape[1]]
    win = np.where(win > 0.2 * win.max(), win, 0)
    return np.array([(win * uu).sum() / win.sum(), (win * vv).sum() / win.sum()])


def check_moves_with_pixels(fn, tol=0.15, perm=(0, 1, 2, 3)):
    """For each corner: draw a dot there, apply ``fn`` (same params), the dot's centroid is the moved label.

    ``perm[k]``: the label index the corner k goes to (hflip relabels).
    """
    _, moved, vis = fn(np.zeros((H, W), np.uint8), CORNERS, VIS)
    for k in range(4):
        img, _, _ = fn(dot_image(*CORNERS[k]), CORNERS, VIS)
        j = perm[k]
        u, v = moved[j]
        if vis[j] and 4 <= u <= W - 5 and 4 <= v <= H - 5:  # the whole dot is in the image
            np.testing.assert_allclose(centroid(img, moved[j]), moved[j], atol=tol, err_msg=f"corner {k}")
    return moved, vis


def test_hflip_relabels_left_and_right():
    moved, vis = check_moves_with_pixels(A.hflip, tol=0.1, perm=A.FLIP_ORDER)
    # the mirrored TL is the old TR, at u -> 159 - u
    np.testing.assert_allclose(moved[0], [159 - CORNERS[3, 0], CORNERS[3, 1]])
    np.testing.assert_allclose(moved[1], [159 - CORNERS[2, 0], CORNERS[2, 1]])
    tl, bl, br, tr = moved
    assert tl[0] < tr[0] and bl[0] < br[0] and tl[1] < bl[1] and tr[1] < br[1]  # still TL, BL, BR, TR
    img = np.arange(H * W, dtype=np.uint32).reshape(H, W).astype(np.uint8)
    out, _, v2 = A.hflip(img, CORNERS, np.array([True, False, True, True]))
    np.testing.assert_array_equal(out, img[:, ::-1])
    assert list(v2) == [True, True, False, True]  # BL's flag went with it to BR
    twice = A.hflip(*A.hflip(img, CORNERS, VIS))
    np.testing.assert_array_equal(twice[0], img)
    np.testing.assert_allclose(twice[1], CORNERS)


def test_hflip_on_a_rendered_gate():
    """A rendered gate flipped: label 0 still sits at the gate's top-left corner in the flipped image."""
    from gatenav.perception.offline.datasets.spec import DatasetConfig
    from gatenav.perception.offline.datasets.generate import ShardGenerator
    from gatenav.perception.offline.datasets.domains import lab_scene

    gen = ShardGenerator(DatasetConfig(domain="lab"))
    try:
        rng = np.random.default_rng(2)
        img, lab, *_ = gen.sample(rng, lab_scene(), 4)
        f_img, f_c, f_v = A.hflip(img, lab.corners, lab.visible)
        np.testing.assert_array_equal(f_img[:, ::-1], img)
        tl, bl, br, tr = f_c
        assert tl[0] < tr[0] and bl[0] < br[0] and f_v.all()
        # each flipped corner shows what the original corner it came from showed
        for k, src in enumerate(A.FLIP_ORDER):
            u, v = np.rint(f_c[k]).astype(int)
            su, sv = np.rint(lab.corners[src]).astype(int)
            assert f_img[v, u] == img[sv, su]
    finally:
        gen.close()


@pytest.mark.parametrize("angle", [-12.0, 7.5])
def test_rotate_moves_labels(angle):
    moved, vis = check_moves_with_pixels(lambda i, c, v: A.rotate(i, c, v, angle))
    # positive angle: counter-clockwise on screen, so the right side goes up
    if angle > 0:
        assert moved[3, 1] < CORNERS[3, 1]
    assert vis.all()


def test_rotate_about_an_off_centre_point_and_out_of_the_image():
    moved, vis = check_moves_with_pixels(lambda i, c, v: A.rotate(i, c, v, 30.0, centre=(20.0, 150.0)))
    assert not vis.all()  # some corners left the image: not visible any more


@pytest.mark.parametrize("scale,centre", [(1.25, None), (1.6, (60.0, 100.0))])
def test_zoom_moves_labels(scale, centre):
    moved, vis = check_moves_with_pixels(lambda i, c, v: A.zoom(i, c, v, scale, centre))
    if centre is None:
        np.testing.assert_allclose(moved, (CORNERS - 79.5) * scale + 79.5)
    with pytest.raises(ValueError):
        A.zoom(np.zeros((H, W), np.uint8), CORNERS, VIS, 0.8)


def test_erase_hides_corners_under_it():
    img = np.full((H, W), 100, np.uint8)
    out, c, vis = A.erase(img, CORNERS, VIS, (30, 25, 50, 45), value=0)
    assert (out[25:45, 30:50] == 0).all() and (out[:25] == 100).all()
    np.testing.assert_allclose(c, CORNERS)
    assert list(vis) == [False, True, True, True]
    _, _, vis = A.erase(img, CORNERS, VIS, (30, 25, 50, 45), value=0, occlude=False)
    assert vis.all()


@pytest.mark.parametrize(
    "fn",
    [
        lambda i, c, v: A.gaussian_blur(i, c, v, 1.2),
        lambda i, c, v: A.motion_blur(i, c, v, 6.0, 30.0),
        lambda i, c, v: A.vignette(i, c, v, 0.4),
        lambda i, c, v: A.gamma_exposure(i, c, v, 0.7, 1.2),
        lambda i, c, v: A.noise(i, c, v, np.random.default_rng(0), 0.0, shot=0.0),
        lambda i, c, v: A.himax_look(i, c, v, np.random.default_rng(0), strength=0.0),
    ],
    ids=["gaussian", "motion", "vignette", "gamma", "noise0", "himax0"],
)
def test_photometric_keep_points_in_place(fn):
    moved, vis = check_moves_with_pixels(fn, tol=0.25)
    np.testing.assert_allclose(moved, CORNERS)
    assert vis.all()


def test_photometric_change_the_pixels():
    rng = np.random.default_rng(0)
    img = np.tile(np.linspace(0, 255, W).astype(np.uint8), (H, 1))
    hx, c, v = A.himax_look(img, CORNERS, VIS, rng)
    assert hx.min() >= 5 and hx.max() <= 230  # narrow dynamic range
    assert abs(hx.astype(float) - img).mean() > 5
    n, _, _ = A.noise(np.full((H, W), 120, np.uint8), CORNERS, VIS, rng, 4.0)
    assert n.std() == pytest.approx(4.0, rel=0.1)
    g, _, _ = A.gamma_exposure(img, CORNERS, VIS, 2.0, 1.0)
    assert g[0, W // 2] < img[0, W // 2]
    vg, _, _ = A.vignette(np.full((H, W), 200, np.uint8), CORNERS, VIS, 0.4)
    assert vg[0, 0] == 120 and vg[80, 80] == 200


@pytest.mark.parametrize("p_flip", [0.0, 1.0])
def test_augmenter_is_reproducible_and_consistent(p_flip):
    geometric = A.AugmentConfig(p_flip=p_flip, p_rotate=1.0, p_zoom=1.0, p_erase=0.0, p_motion_blur=0.0,
                                p_gaussian_blur=0.0, p_vignette=0.0, p_gamma=0.0, p_himax=0.0, p_noise=0.0)
    perm = A.FLIP_ORDER if p_flip else (0, 1, 2, 3)
    for seed in range(4):
        fn = lambda i, c, v, seed=seed: A.Augmenter(geometric)(i, c, v, np.random.default_rng(seed))  # noqa: E731
        check_moves_with_pixels(fn, tol=0.2, perm=perm)
    full = A.Augmenter()
    img = dot_image(*CORNERS[0])
    for seed in range(8):
        a = full(img, CORNERS, VIS, np.random.default_rng(seed))
        b = full(img, CORNERS, VIS, np.random.default_rng(seed))
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
        assert a[0].dtype == np.uint8 and a[0].shape == (H, W) and a[1].shape == (4, 2) and a[2].dtype == bool
