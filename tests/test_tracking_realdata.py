"""KLT on the real Oxford dinosaur turntable images, checked against the sequence's own cameras."""

from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.io as scipy_io

from reconstruct.features.tracking import MonotonicityOptions, track_klt, track_monotonicity

DINO = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "oxford_dinosaur"
N_FRAMES = 6  # 10 degrees apart; enough for 3+ frame tracks and fast (~0.3 s KLT, ~1 s monotonicity)


def load_dino(n_frames):
    if not (DINO / "images").is_dir():
        pytest.skip(f"real data not found at {DINO}")
    images = [cv2.imread(str(DINO / "images" / f"viff.{j:03d}.png"), cv2.IMREAD_GRAYSCALE)
              for j in range(n_frames)]
    if any(img is None for img in images):
        pytest.skip(f"dinosaur images viff.000-{n_frames - 1:03d}.png not readable under {DINO}")
    cells = scipy_io.loadmat(DINO / "dino_Ps_original_oxford.mat")["P"]
    # the original Oxford matrices project to (u = column, v = row), our convention (PROVENANCE.txt)
    P = np.array([cells[0, j] for j in range(n_frames)], dtype=float)
    return images, P


def reprojection_rms_px(P, frame, uv):
    """Linear (DLT) triangulation of one track and its 2D RMS reprojection error in pixels."""
    rows = np.concatenate([uv[:, :1] * P[frame, 2] - P[frame, 0], uv[:, 1:] * P[frame, 2] - P[frame, 1]])
    rows /= np.linalg.norm(rows, axis=1, keepdims=True)
    X = np.linalg.svd(rows)[2][-1]
    x = P[frame] @ X
    return float(np.sqrt(np.mean(np.sum((x[:, :2] / x[:, 2:] - uv) ** 2, axis=1))))


def test_klt_tracks_on_the_dinosaur_agree_with_its_cameras():
    images, P = load_dino(N_FRAMES)
    result = track_klt(images)
    assert result.status == "ok"
    tracks = result.tracks
    errors = []
    for t, n in tracks.track_lengths().items():
        if n >= 3:
            m = tracks.track == t
            errors.append(reprojection_rms_px(P, tracks.frame[m], tracks.uv[m]))
    errors = np.array(errors)
    assert errors.size > 300  # measured 474 tracks of 3+ frames
    # Measured: 90 % below 1 px, median 0.23 px (the published viff.xy tracks: 94 %, 0.27 px).
    # Static background corners and drift onto occluding contours make up the rest.
    assert np.mean(errors < 1.0) > 0.8
    assert np.median(errors) < 0.4


def test_monotonicity_tracks_on_the_dinosaur_agree_with_its_cameras():
    # Features move 20-40 px a view while the blobs lie ~14 px apart: linking by the last velocity
    # guesses (measured 15 % of 713 tracks below 1 px); the flow prediction (default) links them.
    images, P = load_dino(N_FRAMES)
    errors = {}
    for predict, options in (("flow", MonotonicityOptions()),
                             ("velocity", MonotonicityOptions(predict="velocity", max_disp_px=15,
                                                              n_dead=3))):
        tracks = track_monotonicity(images, options).tracks
        errors[predict] = np.array([reprojection_rms_px(P, tracks.frame[tracks.track == t],
                                                        tracks.uv[tracks.track == t])
                                    for t in np.unique(tracks.track)])
    flow = errors["flow"]
    assert flow.size > 800  # measured 1169 tracks of 4+ frames
    # measured 91 % below 1 px, median 0.26 px (KLT on the same frames: 90 %, 0.23 px)
    assert np.mean(flow < 1.0) > 0.8
    assert np.median(flow) < 0.4
    assert np.mean(errors["velocity"] < 1.0) < 0.3  # measured 0.15: the failure the flow fixes
