"""The visual hull (reconstruct.scan.surface) against exact silhouettes of a sphere."""

import numpy as np
import pytest

from reconstruct.scan.surface import (ViewCameras, hull_field, largest_component_filled,
                                      signed_distance_px, temporal_range, touches_border,
                                      vertex_colours, visual_hull)
from turntable_sim.rig import make_rig

RADIUS = 50.0


@pytest.fixture(scope="module")
def ring():
    """24 views 15 deg apart around a sphere of radius 50 at the origin, 45 deg above the
    table, 200x160 px images, and their exact silhouettes (pixel centres whose ray meets the ball)."""
    rig = make_rig(700.0, (200, 160), tilt_deg=135.0, distance=600.0,
                   angles_deg=np.arange(24) * 15.0)
    poses = [rig.pose_cam_obj(j) for j in range(rig.n_frames)]
    cams = ViewCameras(rig.K, np.zeros(5), np.array([R for R, _ in poses]),
                       np.array([t for _, t in poses]), rig.image_size)
    W, H = rig.image_size
    uu, vv = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = np.linalg.solve(rig.K, np.stack([uu.ravel(), vv.ravel(), np.ones(W * H)]))
    masks = []
    for R, t in poses:
        o, d = -R.T @ t, R.T @ rays
        b = o @ d
        disc = b * b - np.sum(d * d, axis=0) * (o @ o - RADIUS ** 2)
        masks.append((disc > 0).reshape(H, W))
    return cams, masks


def test_signed_distance_is_zero_on_the_outline():
    mask = np.zeros((9, 9), bool)
    mask[2:7, 2:7] = True
    sd = signed_distance_px(mask)
    assert sd[4, 4] == pytest.approx(2.5) and sd[2, 4] == pytest.approx(0.5)
    assert sd[1, 4] == pytest.approx(-0.5) and sd[0, 4] == pytest.approx(-1.5)
    ring_mask = mask.copy()
    ring_mask[4, 4] = False
    ring_mask[0, 0] = True                            # a hole and a speck
    assert np.array_equal(largest_component_filled(ring_mask), mask)


def test_visual_hull_of_a_sphere(ring):
    cams, masks = ring
    points = np.random.default_rng(0).normal(size=(50, 3))
    points = RADIUS * points / np.linalg.norm(points, axis=1, keepdims=True)
    surface = visual_hull(masks, cams, points, n_voxels=80)
    mesh = surface.mesh()
    assert mesh.is_watertight and mesh.volume > 0               # closed, normals outward
    r = np.linalg.norm(surface.vertices, axis=1)
    z = surface.vertices[:, 2]
    # the hull holds the ball (a pixel of slack: 600 / 700 = 0.86 units per pixel at the centre)
    assert r.min() > RADIUS - 1.0
    # near the equator every view sees the outline: the hull is the ball to about a pixel
    equator = np.abs(z) < 0.3 * RADIUS
    assert np.percentile(np.abs(r[equator] - RADIUS), 95) < 1.0
    # above the pole no view sees past the ball: the hull's top is where the axis meets the
    # tangent cones from the cameras (distance D, elevation e): D z cos e = R |(D cos e, z - D sin e)|
    # (R / cos e = 1.41 R for cameras at infinity; 1.31 R here); the cones' apex is cut by up to
    # a voxel or two on the grid
    D, c = 600.0, np.sqrt(0.5)
    a, b, k = (D * c) ** 2 - RADIUS ** 2, 2 * RADIUS ** 2 * D * c, -(RADIUS * D) ** 2
    z_top = (-b + np.sqrt(b * b - 4 * a * k)) / (2 * a)
    assert z_top == pytest.approx(1.31 * RADIUS, rel=0.01)
    assert z_top - 2 * surface.voxel < z.max() <= z_top + 0.5
    assert surface.summary(True)["faces"] == len(mesh.faces)


def test_vertex_colours_come_from_the_facing_views(ring):
    cams, masks = ring
    surface = visual_hull(masks, cams, RADIUS * np.eye(3), n_voxels=40)
    images = [np.full(m.shape + (3,), (10 * j, 100, 200), np.uint8) for j, m in enumerate(masks)]
    colours = vertex_colours(surface, images, cams, masks)
    assert colours.shape == (len(surface.vertices), 3)
    seen = colours[:, 1] != 128
    np.testing.assert_array_equal(colours[seen, 1:], np.tile([100, 200], (seen.sum(), 1)))
    # cameras 45 deg above: all but the underside faces a camera
    assert np.all(seen[surface.vertices[:, 2] > -0.2 * RADIUS])
    # a vertex facing view 0's camera takes the median over the views around it
    front = np.argmax(surface.vertices @ cams.centres_in_obj()[0])
    assert colours[front, 0] in range(0, 240, 5)


def test_outside_the_image_is_carved_unless_the_object_is_cut_off(ring):
    cams, masks = ring
    far = np.array([[0.0, 0.0, -2000.0], [0.0, 0.0, 0.0]])       # far below: out of every image
    # (without the rule no view would carve the first point: it projects inside no image)
    phi = hull_field(far, masks, cams, clamp_px=5.0)
    assert phi[0] == -5.0 and phi[1] > 0
    cut = [m.copy() for m in masks]
    for m in cut:
        m[:, :3] = True                                              # every silhouette at the border
    assert touches_border(cut[0]) and not touches_border(masks[0])


def test_temporal_range():
    a, b = np.full((2, 2), 10, np.uint8), np.full((2, 2), 10, np.uint8)
    b[0, 0] = 200
    assert temporal_range([a, b, a]).tolist() == [[190, 0], [0, 0]]


def test_colours_are_sampled_at_more_pixels_than_cv2_remap_takes_in_one_map():
    """cv2.remap refuses a map of SHRT_MAX (32767) rows or more; the demo's hull has more vertices.
    Bilinear samples of a linear ramp are exact before remap rounds them to the uint8 image's levels
    (so within 0.5, plus float32 coordinates); a sample put at another pixel would be far off."""
    from reconstruct.features.colour import sample_rgb

    h, w = 64, 256
    image = np.zeros((h, w, 3), np.uint8)
    image[..., 0] = np.arange(w, dtype=np.uint8)[None, :]
    image[..., 1] = (4 * np.arange(h)).astype(np.uint8)[:, None]
    rng = np.random.default_rng(0)
    uv = np.column_stack([rng.uniform(0, w - 1, 40000), rng.uniform(0, h - 1, 40000)])
    rgb = sample_rgb(image, uv)
    assert rgb.shape == (40000, 3)
    assert np.abs(rgb[:, 0] - uv[:, 0]).max() <= 0.51 and np.abs(rgb[:, 1] - 4 * uv[:, 1]).max() <= 0.51


def test_points_outside_the_hull_are_counted_and_warned_of(ring):
    """Points on the ball lie inside every exact silhouette (none outside, no warning); with every
    silhouette eroded by 5 px (too tight, as a failed segmentation) most lie outside and the
    surface carries a warning."""
    import cv2

    from reconstruct.scan.outputs import OUTSIDE_PX, points_outside

    cams, masks = ring
    points = np.random.default_rng(1).normal(size=(60, 3))
    points = RADIUS * points / np.linalg.norm(points, axis=1, keepdims=True)
    exact = points_outside(points, masks, cams)
    assert exact == {"points_outside": 0, "points_checked": 60}
    kernel = np.ones((11, 11), np.uint8)           # 5 px each way, more than OUTSIDE_PX = 2
    assert 5 > OUTSIDE_PX
    tight = [cv2.erode(m.astype(np.uint8), kernel).astype(bool) for m in masks]
    eroded = points_outside(points, tight, cams)
    assert eroded["points_outside"] > 30 and "carved too far" in eroded["warning"]
