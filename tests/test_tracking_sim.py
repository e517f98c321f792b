"""Both trackers on short sequences rendered by turntable_sim, judged against the simulator's truth."""

import importlib.util
from collections import Counter
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from reconstruct.features.tracking import (MonotonicityOptions, deadband_for_noise, score_tracks, track_klt,
                                  track_monotonicity)
from reconstruct.features.tracks import Tracks
from turntable_sim.presets import simulate


def truth_tracks(truth, key):
    """Tracks (id = point index) from a per-frame, per-point list of [u, v] or None."""
    rows = [(f, i, uv) for f, frame in enumerate(truth[key]) for i, uv in enumerate(frame) if uv is not None]
    return Tracks(np.array([r[0] for r in rows]), np.array([r[1] for r in rows]),
                  np.array([r[2] for r in rows], float))


@pytest.fixture(scope="module")
def sphere():
    # small blobs (3 px radius), 1 degree steps as in the paper's sphere test; ~1 s to render
    sim = simulate("object", "textured-sphere", seed=1, frames=6, step_deg=1.0, blob_radius=1.5,
                   supersample=2)
    truth = sim.truth
    blob_radius_px = truth["blob_radius"] * truth["K"][0][0] / truth["distance"]
    return sim.images, truth, blob_radius_px


def test_monotonicity_tracks_the_rendered_blobs(sphere):
    images, truth, _ = sphere
    s = 1.2  # 0.4 x the blob radius in pixels
    noise = truth["render"]["noise_gray"]
    opts = MonotonicityOptions(sigma_low_px=s, sigma_high_px=3 * s, polarity="dark",
                               n_dead=deadband_for_noise(noise, s, 3 * s))
    result = track_monotonicity(images, opts)
    score = score_tracks(result.tracks, truth_tracks(truth, "centroids_px"))
    # measured: 85 % of the points seen (tracks of 4+ frames), RMS 0.15 px against the rendered
    # blob centroids, 69 tracks for 68 matches, no switches. Misses are blobs foreshortened at
    # the limb and blobs seen in fewer than 4 of the 6 frames.
    assert score.fraction_tracked > 0.8
    assert score.rms_px < 0.3
    assert score.n_wrong_obs == 0
    assert score.n_found <= 1.1 * score.n_matched


def test_klt_follows_the_rendered_blobs_within_a_blob_radius(sphere):
    images, truth, radius_px = sphere
    score = score_tracks(track_klt(images).tracks, truth_tracks(truth, "centroids_px"),
                         max_dist_px=radius_px)
    # KLT corners sit on blob rims, up to a radius from the centroid, so tracks are associated
    # within one blob radius and judged by their offset-free RMS (measured 74 %, 0.10 px).
    assert score.fraction_tracked > 0.6
    assert score.rms_offset_free_px < 0.2
    assert score.n_wrong_obs == 0


@lru_cache(maxsize=1)
def load_bench_scan():
    path = Path(__file__).resolve().parents[1] / "bench" / "scan.py"
    spec = importlib.util.spec_from_file_location("bench_scan", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def small_cube():
    # textured-cube at half scale: 10 frames of 5 deg, 320x240 px, blobs 2.5 px in radius that
    # move up to 6.5 px a frame, as far as their spacing; ~0.4 s to render
    sim = simulate("object", "textured-cube", seed=0, frames=10, supersample=2,
                   image_size=(320, 240), f_px=700.0)
    return sim.images, sim.truth


def track_classes(images, truth, **options):
    s = 1.0  # 0.4 x the blob radius in pixels
    opts = MonotonicityOptions(sigma_low_px=s, sigma_high_px=3 * s, max_blob_px=40, min_length=2,
                               n_dead=deadband_for_noise(truth["render"]["noise_gray"], s, 3 * s),
                               **options)
    classes = load_bench_scan().classify_tracks(truth, track_monotonicity(images, opts).tracks)
    return Counter(kind for kind, _ in classes.values())


def test_truth_classifier_finds_the_rendered_blob_centres_fixed(small_cube):
    images, truth = small_cube
    tracks = truth_tracks(truth, "centroids_px")
    kinds = Counter(kind for kind, _ in load_bench_scan().classify_tracks(truth, tracks).values())
    # measured 79 of 80 fixed; the other 'jumps' (its rendered centroid moves by more than 2 px
    # against the surface point's projection from one frame to the next)
    assert kinds["fixed"] >= 0.95 * tracks.n_tracks


def test_false_track_filters_remove_truth_classified_bad_tracks(small_cube):
    images, truth = small_cube
    # Linking by the last velocity needs a radius above the 6.5 px step, so new tracks often
    # take a neighbour: measured 22 tracks that jump between features, 24 that slide off their point.
    velocity = track_classes(images, truth, max_disp_px=8.0, predict="velocity")
    split = track_classes(images, truth, max_disp_px=8.0, predict="velocity", max_accel_px=2.0)
    flow = track_classes(images, truth, max_disp_px=2.0, predict="flow")
    assert velocity["jumps"] >= 10 and velocity["slides"] >= 10
    # the jump split cuts switches into pieces that each follow one feature (measured 22 -> 2
    # jumping tracks and 138 -> 159 fixed ones)
    assert split["jumps"] <= 0.25 * velocity["jumps"]
    assert split["fixed"] > velocity["fixed"]
    # Lucas-Kanade prediction links the right blob in the first place: measured no jumping or
    # sliding track and 176 fixed ones; the rest are tracks at the silhouette or on the table
    assert flow["jumps"] + flow["slides"] <= 2
    assert flow["fixed"] >= 1.2 * velocity["fixed"]
