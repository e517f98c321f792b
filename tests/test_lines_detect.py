"""Image line detection and matching (reconstruct.scan.lines): LSD + merging on drawn wires, the ridge
refit, frame-to-frame matching with orientation, the static-background filter, and a rendered cube
sequence from images to tracked segments."""

import numpy as np
import pytest

from reconstruct.features.segments import (detect_segments, detect_sequence, label_with_truth, match_segments, merge_collinear)
from turntable_sim.presets import simulate


def wire_image(segments, size=(200, 240), width=2.0, level=220.0, blur=0.7, seed=0):
    """Bright wires of ``width`` px on a dark background, drawn by point sampling (4x4 per pixel)
    in the pixel convention of docs/conventions.md, blurred, with 2 gray levels of noise."""
    import cv2
    H, W = size
    ss = 4
    off = (np.arange(ss) + 0.5) / ss - 0.5
    v = (np.arange(H)[:, None] + off[None]).ravel()
    u = (np.arange(W)[:, None] + off[None]).ravel()
    V, U = np.meshgrid(v, u, indexing="ij")
    img = np.full(V.shape, 30.0)
    for a, b in segments:
        a, b = np.asarray(a, float), np.asarray(b, float)
        d = b - a
        t = np.clip(((U - a[0]) * d[0] + (V - a[1]) * d[1]) / (d @ d), 0, 1)
        dist = np.hypot(U - a[0] - t * d[0], V - a[1] - t * d[1])
        img[dist < width / 2] = level
    img = img.reshape(H, ss, W, ss).mean(axis=(1, 3))
    img = cv2.GaussianBlur(img, (0, 0), blur)
    img += np.random.default_rng(seed).normal(0, 2.0, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def perpendicular(found, a, b):
    d = (np.asarray(b) - a) / np.linalg.norm(np.asarray(b) - a)
    n = np.array([-d[1], d[0]])
    return np.array([n @ (found[:2] - a), n @ (found[2:] - a)])


TRUE = [((40.3, 50.2), (190.7, 70.9)), ((60.5, 170.1), (120.2, 30.6))]


@pytest.mark.parametrize("ridge", [False, True])
def test_detect_one_segment_per_wire(ridge):
    img = wire_image(TRUE)
    found = detect_segments(img, ridge=ridge)
    # the two wires cross: LSD splits them there; merging must give back one segment per wire
    assert len(found) == 2
    for a, b in TRUE:
        mids = (found[:, :2] + found[:, 2:]) / 2
        k = int(np.argmin(np.linalg.norm(mids - (np.add(a, b) / 2), axis=1)))
        # the centre line: within 0.3 px across (blur 0.7, noise 2 of 190 gray levels); the ends
        # within 3 px along (LSD stops where the blurred tip fades)
        assert np.max(np.abs(perpendicular(found[k], np.array(a), b))) < 0.3
        ends = found[k].reshape(2, 2)
        assert min(np.linalg.norm(ends[0] - a), np.linalg.norm(ends[1] - a)) < 3.0


def test_detect_bad_input():
    with pytest.raises(ValueError, match="uint8"):
        detect_segments(np.zeros((10, 10)))
    assert detect_segments(np.zeros((50, 50), np.uint8)).shape == (0, 4)


def test_merge_keeps_separate_lines_apart():
    segs = np.array([[0.0, 0, 50, 0], [54, 0.5, 100, 0.5], [0, 20, 50, 20], [0, 0, 0, 50]])
    merged = merge_collinear(segs)
    assert len(merged) == 3                    # pieces 0-1 (4 px gap) join; the parallel and the crossing not


def test_match_segments_tracks_orientation_and_drops_static():
    frames = []
    for j in range(5):
        moving = np.array([[10.0 + 2 * j, 10, 60 + 2 * j, 20], [80, 90 + j, 20, 95 + j]])
        if j % 2:
            moving[1] = moving[1, [2, 3, 0, 1]]    # the detector may report a segment reversed
        static = np.array([[100.0, 100, 150, 100]])
        frames.append(np.vstack([moving, static]))
    segs = match_segments(frames)
    assert sorted(np.unique(segs.segment).tolist()) == [0, 1]      # the static one is dropped
    for sid in (0, 1):
        sel = segs.segment == sid
        d = segs.uv2[sel] - segs.uv1[sel]
        assert np.all(d @ d[0] > 0)                                # one orientation throughout
    with pytest.raises(ValueError, match="no segments"):
        match_segments([np.zeros((0, 4))] * 3)


def test_rendered_cube_to_tracks():
    sim = simulate("lines", "szeliski93-cube-lines", seed=1, frames=5)
    per = detect_sequence(sim.images)
    segs = match_segments(per)
    c = np.array(sim.truth["centres_px"], float)
    labels = label_with_truth(segs, c.reshape(len(c), -1, 2, 2))
    # the turntable rim is gone (static), every kept track follows a true edge, and most edges
    # are found (measured 12 of 15 over 5 frames: in frame 0 some edges coincide in the image at
    # this 45-degree view, and tracks need 3 frames)
    assert len(labels) == np.unique(segs.segment).size
    assert len(set(labels.values())) >= 11
    with pytest.raises(ValueError, match="at least 3"):
        detect_sequence(sim.images[:2])


def test_nearly_coincident_wires_neither_pull_nor_mix():
    # two wires from one vertex, 10 px apart at the far end (where cube edges nearly coincide in
    # the image), and a lone wire: every refined segment lies on one true wire
    wires = [((20.3, 100.2), (220.6, 100.9)), ((20.3, 100.2), (220.1, 110.7)),
             ((120.4, 20.5), (125.8, 80.3))]
    found = detect_segments(wire_image(wires, size=(160, 240)), ridge=True)
    assert len(found) >= 2
    for seg in found:
        off = min(np.max(np.abs(perpendicular(seg, np.array(a), b))) for a, b in wires)
        # measured 0.03-0.28 px (the worst is the end extrapolated to the shared vertex); the
        # centroid refit this replaced gave 1.3 and 1.5 px on the two converging wires
        assert off < 0.4, (seg, off)


def test_rendered_cube_images_to_3d_segments():
    """The rendered cube preset, 8 frames: images -> LSD + ridge refit -> matching -> 3D."""
    from reconstruct.geometry.line_align import align_to_lines, point_to_line_3d
    from reconstruct.scan.inputs import segment_problem_inputs
    from reconstruct.scan.lines import LineSfmOptions, reconstruct_segments
    from reconstruct.geometry.rig import Camera
    sim = simulate("lines", "szeliski93-cube-lines", seed=1)
    t = sim.truth
    segs = match_segments(detect_sequence(sim.images, ridge=True))
    c = np.array(t["centres_px"], float)
    labels = label_with_truth(segs, c.reshape(len(c), -1, 2, 2))
    # every kept track follows one true edge over all its frames (measured 12 of 12, 12 edges)
    assert len(labels) == np.unique(segs.segment).size and len(set(labels.values())) >= 11
    inp = segment_problem_inputs(segs, sigma_px=0.5)
    K = t["K"]
    cam = Camera(K[0][0], (K[0][2], K[1][2]), tuple(t["q_cam_table"]), tuple(t["t"]))
    res = reconstruct_segments(inp, cam, LineSfmOptions("turntable", reject_sigma=3.0))
    assert res.usable
    ends = np.asarray(t["points"])[np.asarray(t["segments"])]
    true_lines = ends[[labels[int(s)] for s in inp.segment_ids]]
    al = align_to_lines(res.segments_xyz(), true_lines)
    off = np.linalg.norm(point_to_line_3d(al.aligned_ends.reshape(-1, 3), np.repeat(true_lines, 2, 0)), axis=1)
    # cube side 100. Measured median 0.46, RMS 0.98; the same observations made from the exact
    # edges with Gaussian noise of the detections' 0.12 px give median 0.55-1.57, RMS 1.2-2.5
    # (bench/lines.py images, 5 noise seeds). Before the ridge peaks: median 11.9, RMS 30.8.
    assert np.median(off) < 1.5 and al.rms_lines < 3.0
