"""Monotonicity-operator and KLT trackers on synthetic blob sequences with known motion."""

import io
import sys

import numpy as np
import pytest

from reconstruct.features.tracking import (KltOptions, MonotonicityOptions, bandpass, bandpass_noise_gain,
                                  deadband_for_noise, detect_monotonicity_features,
                                  monotonicity_classes, quadratic_vertex, score_tracks,
                                  split_at_jumps, track_klt, track_monotonicity)
from reconstruct.features.tracks import Tracks

AMPLITUDE = 60.0  # gray levels above/below the background of 128
SIGMA_BLOB_PX = 2.0


def render_blobs(shape, uv, amplitude, rng=None, noise=0.0):
    """Gaussian blobs on a gray background, rounded to uint8. Pixel (row i, col j) is (u=j, v=i)."""
    h, w = shape
    v, u = np.mgrid[0:h, 0:w].astype(float)
    img = np.full(shape, 128.0)
    for (pu, pv), a in zip(uv, amplitude):
        img += a * np.exp(-((u - pu) ** 2 + (v - pv) ** 2) / (2 * SIGMA_BLOB_PX ** 2))
    if noise:
        img += rng.normal(0.0, noise, shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def blob_sequence(seed=0, n_frames=12, shape=(160, 200), step_deg=2.0, drift_px=0.3, noise=1.0,
                  vanish=None):
    """Bright and dark blobs on a jittered grid, turning about the image centre and drifting right.

    ``vanish`` maps a blob index to the first frame where it is gone. Returns ``(images, truth)``
    with the truth as Tracks (track id = blob index) of the blobs present and inside the image.
    """
    rng = np.random.default_rng(seed)
    vanish = vanish or {}
    h, w = shape
    gu, gv = np.meshgrid(np.arange(20, w - 19, 18.0), np.arange(20, h - 19, 18.0))
    uv0 = np.column_stack([gu.ravel(), gv.ravel()]) + rng.uniform(-3, 3, (gu.size, 2))
    amplitude = np.where(rng.random(len(uv0)) < 0.5, AMPLITUDE, -AMPLITUDE)
    centre = np.array([(w - 1) / 2, (h - 1) / 2])
    images, frame, track, uv = [], [], [], []
    for f in range(n_frames):
        th = np.deg2rad(step_deg * f)
        rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        uv_f = (uv0 - centre) @ rot.T + centre + [drift_px * f, 0.0]
        present = np.array([f < vanish.get(k, n_frames) for k in range(len(uv0))])
        images.append(render_blobs(shape, uv_f[present], amplitude[present], rng, noise))
        inside = present & (uv_f[:, 0] >= -0.5) & (uv_f[:, 0] <= w - 0.5) & \
            (uv_f[:, 1] >= -0.5) & (uv_f[:, 1] <= h - 0.5)
        frame += [f] * int(inside.sum())
        track += list(np.flatnonzero(inside))
        uv.append(uv_f[inside])
    return np.array(images), Tracks(np.array(frame), np.array(track), np.concatenate(uv))


def crb_rms_px(noise):
    """Cramér–Rao bound on the 2D RMS position error of one Gaussian blob.

    Fisher information per axis is sum (dI/du)^2 / s^2 = (pi/2) A^2 / s^2 (independent of the blob
    width); the noise variance includes uint8 rounding (1/12 gray level^2).
    """
    s = np.sqrt(noise ** 2 + 1.0 / 12.0)
    return np.sqrt(2.0) * s / (AMPLITUDE * np.sqrt(np.pi / 2.0))


# -- the operator's pieces -----------------------------------------------------------------------------
def test_monotonicity_classes_count_neighbours_outside_the_deadband():
    b = np.array([[0, 0, 0, 0],
                  [0, 5, 4.5, 0],
                  [0, 0, 9, 0],
                  [0, 0, 0, 0]], float)
    darker, brighter = monotonicity_classes(b, n_dead=1.0)
    # (1,1)=5: darker than 6 zeros, 4.5 lies in the deadband, 9 is brighter.
    assert (darker[1, 1], brighter[1, 1]) == (6, 1)
    # (1,2)=4.5: 5 is within the deadband, 9 brighter, 6 zeros darker.
    assert (darker[1, 2], brighter[1, 2]) == (6, 1)
    assert (darker[2, 2], brighter[2, 2]) == (8, 0)  # the peak: class 8
    assert (darker[2, 1], brighter[2, 1]) == (0, 3)  # 0 beside 5, 4.5, 9; other zeros are ties
    assert np.all(darker[0] == -1) and np.all(brighter[:, -1] == -1)  # borders have no class
    darker0, _ = monotonicity_classes(b, n_dead=0.0)
    assert darker0[1, 1] == 7  # without the deadband 4.5 counts as darker


def test_bandpass_removes_constant_and_keeps_blob_sign():
    flat = bandpass(np.full((40, 50), 77.0), 1.0, 4.0)
    assert np.max(np.abs(flat)) < 1e-4  # float32 rounding of two equal blurs
    img = render_blobs((40, 50), [(20.0, 15.0), (35.0, 25.0)], [AMPLITUDE, -AMPLITUDE])
    b = bandpass(img, 1.0, 4.0)
    assert b[15, 20] > 10 and b[25, 35] < -10  # well above the deadband at both blobs


def test_quadratic_vertex_is_exact_on_a_quadratic():
    v, u = np.mgrid[0:7, 0:9].astype(float)
    hess = np.array([[-2.0, 0.6], [0.6, -1.5]])
    vertex = np.array([4.3, 2.8])
    d = np.stack([u - vertex[0], v - vertex[1]], -1)
    b = 10.0 + 0.5 * np.einsum("...i,ij,...j->...", d, hess, d)
    uv, h = quadratic_vertex(b, np.array([3, 2]), np.array([4, 5]))
    # central differences are exact for a quadratic: only float64 rounding remains
    np.testing.assert_allclose(uv, [vertex, vertex], atol=1e-12)
    np.testing.assert_allclose(h, [hess, hess], atol=1e-12)


@pytest.mark.parametrize("sigmas", [(1.0, 4.0), (2.0, 6.0), (1.5, 3.0)])
def test_bandpass_noise_gain_matches_a_seeded_monte_carlo(sigmas):
    rng = np.random.default_rng(10)
    noise = rng.normal(0.0, 1.0, (384, 384)).astype(np.float32)
    measured = bandpass(noise, *sigmas)[40:-40, 40:-40].std()  # away from the mirrored border
    # continuous-Gaussian formula vs sampled kernels: measured within 3 %; MC error ~0.3 %
    assert measured == pytest.approx(bandpass_noise_gain(*sigmas), rel=0.05)
    assert deadband_for_noise(2.0, *sigmas, n_sigma=3.0) == pytest.approx(
        6.0 * bandpass_noise_gain(*sigmas))


def test_edges_give_no_features_but_ridge_fragments_would_pass_without_the_curvature_test():
    v, u = np.mgrid[0:80, 0:100]
    disk = np.where((u - 50.3) ** 2 + (v - 40.6) ** 2 < 30 ** 2, 200, 60).astype(np.uint8)
    uv, _ = detect_monotonicity_features(disk)
    assert len(uv) == 0
    uv, _ = detect_monotonicity_features(disk, MonotonicityOptions(max_curvature_ratio=1e9))
    assert len(uv) > 10  # measured 26 fragments of the band-passed rim


def test_polarity_option_selects_extreme_classes():
    img = render_blobs((40, 80), [(20.0, 20.0), (60.0, 20.0)], [AMPLITUDE, -AMPLITUDE])
    for polarity, want in (("both", [1, -1]), ("bright", [1]), ("dark", [-1])):
        uv, pol = detect_monotonicity_features(img, MonotonicityOptions(polarity=polarity))
        assert pol.tolist() == want


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_single_blob_is_found_at_its_centre(sign):
    centre = (37.3, 21.8)
    img = render_blobs((48, 64), [centre], [sign * AMPLITUDE])
    uv, polarity = detect_monotonicity_features(img)
    assert polarity.tolist() == [int(sign)]
    # pixel-centre convention: the only error is the quadratic fit's bias (< 0.03 px on this blob)
    np.testing.assert_allclose(uv[0], centre, atol=0.03)


# -- trackers on a sequence with known motion --------------------------------------------------------
@pytest.fixture(scope="module")
def noisy_sequence():
    return blob_sequence(seed=3, noise=2.0)


def test_monotonicity_tracker_recovers_tracks_to_near_the_bound(noisy_sequence):
    images, truth = noisy_sequence
    # n_dead = 3 sigma of the band-passed noise: noise 2 through G(1) - G(4) has sigma ~0.6
    result = track_monotonicity(images, MonotonicityOptions(n_dead=2.0))
    assert result.status == "ok" and result.options.n_dead == 2.0  # the result keeps its settings
    score = score_tracks(result.tracks, truth)
    assert score.fraction_tracked == 1.0 and score.n_wrong_obs == 0
    assert score.n_matched == score.n_found  # no spurious tracks
    assert score.mean_length > 11.5  # 12 frames; a blob or two leaves the image early
    crb = crb_rms_px(2.0)
    # Measured 1.55x the bound (the 3x3 quadratic uses few pixels); 1x-2.5x brackets that and
    # fails both for a tracker that knows the truth and for one that has lost sub-pixel accuracy.
    assert crb <= score.rms_px <= 2.5 * crb


def test_klt_tracker_recovers_tracks(noisy_sequence):
    images, truth = noisy_sequence
    result = track_klt(images)
    assert result.status == "ok"
    score = score_tracks(result.tracks, truth)
    assert score.fraction_tracked == 1.0
    assert score.mean_length > 11.5
    # KLT starts on a whole pixel and keeps that offset: |offset| <= 0.71 px, RMS ~0.41 px if
    # uniform; measured 0.48.
    assert score.rms_px < 0.6
    crb = crb_rms_px(2.0)
    # after removing each track's constant offset: measured 1.07x the single-blob bound
    assert 0.5 * crb <= score.rms_offset_free_px <= 2.5 * crb


def test_zero_noise_monotonicity_error_is_the_fit_bias_only():
    images, truth = blob_sequence(seed=4, noise=0.0)
    score = score_tracks(track_monotonicity(images).tracks, truth)
    assert score.fraction_tracked == 1.0
    assert score.rms_px < 0.03  # bias of the 3x3 quadratic on a sigma-2 Gaussian (measured 0.015)


def test_plain_blob_centroid_is_coarser():
    images, truth = blob_sequence(seed=5, noise=1.0)
    score = score_tracks(track_monotonicity(images, MonotonicityOptions(subpixel=False)).tracks, truth)
    assert score.fraction_tracked == 1.0
    # blobs of 1-4 pixels: centroids quantised to ~1/2 px steps (measured 0.20 px RMS)
    assert 0.1 < score.rms_px < 0.35


@pytest.mark.parametrize("tracker", [track_monotonicity, track_klt])
def test_tracks_end_cleanly_when_a_feature_disappears(tracker):
    vanish = {5: 4, 20: 6, 33: 9}
    images, truth = blob_sequence(seed=6, noise=1.0, vanish=vanish)
    tracks = tracker(images).tracks
    score = score_tracks(tracks, truth)
    assert score.n_wrong_obs == 0  # no track continues onto background or another blob
    for blob, gone in vanish.items():
        seen = truth.frame[truth.track == blob]
        assert seen.max() == gone - 1
        last = truth.uv[(truth.track == blob) & (truth.frame == gone - 1)][0]
        at_last = (tracks.frame == gone - 1) & (np.linalg.norm(tracks.uv - last, axis=1) < 1.0)
        assert at_last.sum() == 1
        track_id = tracks.track[at_last][0]
        assert tracks.frame[tracks.track == track_id].max() == gone - 1


def test_track_ids_are_consecutive_in_order_of_first_appearance():
    images, _ = blob_sequence(seed=7, n_frames=5)
    tracks = track_monotonicity(images).tracks
    ids = tracks.track
    assert set(ids) == set(range(tracks.n_tracks))
    first = [tracks.frame[ids == t].min() for t in range(tracks.n_tracks)]
    assert first == sorted(first)
    lengths = np.bincount(ids)
    assert lengths.min() >= 2  # min_length
    for t in range(tracks.n_tracks):
        f = np.sort(tracks.frame[ids == t])
        assert np.all(np.diff(f) == 1)  # no gaps


def test_flow_prediction_follows_steps_larger_than_half_the_blob_spacing():
    # Blobs 12-24 px apart drifting 12 px a frame: from a new track's zero velocity the nearest
    # blob is often the neighbour; Lucas-Kanade flow predicts every blob to well within 2 px.
    images, truth = blob_sequence(seed=10, n_frames=6, shape=(160, 240), step_deg=0.0, drift_px=12.0)
    linking = dict(min_length=2)  # judge the links, not the lengths
    velocity = track_monotonicity(images, MonotonicityOptions(max_disp_px=15.0, predict="velocity",
                                                              **linking))
    flow = track_monotonicity(images, MonotonicityOptions(max_disp_px=2.0, predict="flow", **linking))
    velocity, flow = velocity.tracks, flow.tracks
    by_velocity, by_flow = score_tracks(velocity, truth), score_tracks(flow, truth)
    assert by_velocity.fraction_tracked < 0.6  # measured 0.46, 131 tracks for 84 blobs
    assert by_flow.fraction_tracked == 1.0 and by_flow.n_wrong_obs == 0
    assert by_flow.n_found == by_flow.n_matched  # every track is a blob's
    assert by_flow.rms_px < 0.1  # the blob positions are the detector's (measured 0.04 px)


def test_split_at_jumps_cuts_switches_and_outliers_but_not_smooth_motion():
    f = np.arange(10)
    smooth = np.c_[10 + 3.0 * f + 0.1 * f ** 2, 5 + 0.5 * f]  # second difference 0.2 px
    switch = smooth + np.where(f >= 6, 8.0, 0.0)[:, None]      # onto another feature at frame 6
    outlier = smooth + np.where(f == 3, 8.0, 0.0)[:, None]     # one wrong observation
    frame, track = np.tile(f, 3), np.repeat([0, 1, 2], 10)
    uv = np.concatenate([smooth, switch, outlier])
    shuffle = np.random.default_rng(11).permutation(30)          # row order must not matter
    pieces = split_at_jumps(frame[shuffle], track[shuffle], uv[shuffle], max_accel_px=3.0)
    new = np.empty(30, np.int64)
    new[shuffle] = pieces

    def frames_of(old):
        ids = new[track == old]
        return [frame[track == old][ids == i].tolist() for i in np.unique(ids)]

    assert frames_of(0) == [list(range(10))]
    assert frames_of(1) == [[0, 1, 2, 3, 4, 5], [6], [7, 8, 9]]
    assert frames_of(2) == [[0, 1, 2], [3], [4], [5, 6, 7, 8, 9]]
    assert np.unique(new).tolist() == list(range(8))
    with pytest.raises(ValueError, match=r"uv \(N, 2\)"):
        split_at_jumps(frame, track, uv[:, :1], 3.0)


@pytest.mark.parametrize("tracker, options", [(track_monotonicity, MonotonicityOptions),
                                              (track_klt, KltOptions)])
def test_jump_split_leaves_smooth_tracks_whole(tracker, options, noisy_sequence):
    # 2 deg/frame about the centre: the largest true second difference is 0.06 px per frame^2
    images, truth = noisy_sequence
    plain = tracker(images, options()).tracks
    split = tracker(images, options(max_accel_px=1.0)).tracks
    assert split.n_tracks == plain.n_tracks
    assert score_tracks(split, truth).fraction_tracked == 1.0


# -- degenerate and bad input --------------------------------------------------------------------------
@pytest.mark.parametrize("tracker", [track_monotonicity, track_klt])
def test_one_frame_gives_no_tracks(tracker):
    images, _ = blob_sequence(n_frames=1)
    result = tracker(images)
    assert result.status == "too_few_frames" and len(result.tracks) == 0 and not result.usable


@pytest.mark.parametrize("tracker", [track_monotonicity, track_klt])
def test_blank_images_give_no_tracks(tracker):
    result = tracker(np.full((4, 60, 80), 128, np.uint8))
    assert result.status == "no_features" and len(result.tracks) == 0
    assert result.n_features.tolist() == [0, 0, 0, 0]


def test_pure_noise_gives_no_monotonicity_features():
    rng = np.random.default_rng(8)
    images = np.clip(np.round(128 + rng.normal(0, 1.0, (3, 60, 80))), 0, 255)
    # noise 1 through the band-pass has sigma ~0.3 gray levels, far inside the deadband of 2
    assert track_monotonicity(images).status == "no_features"


@pytest.mark.parametrize("images, message", [
    ([], "at least one image"),
    (np.zeros((3, 20, 20, 3), np.uint8), r"shape \(3, 20, 20, 3\)"),
    ([np.zeros((20, 20, 3), np.uint8)], "2D grayscale"),
    ([np.zeros((20, 20), np.uint8), np.zeros((20, 21), np.uint8)], "one shape"),
    ([np.full((20, 20), 300.0)], r"gray levels in \[0, 255\]"),
    ([np.full((20, 20), np.nan)], "finite gray levels"),
    ([np.zeros((20, 20), complex)], "uint8 or float"),
    ([np.zeros((2, 20), np.uint8)], "at least 3"),
])
@pytest.mark.parametrize("tracker", [track_monotonicity, track_klt])
def test_bad_images_raise_value_error(tracker, images, message):
    with pytest.raises(ValueError, match=message):
        tracker(images)


@pytest.mark.parametrize("make, message", [
    (lambda: MonotonicityOptions(sigma_low_px=4.0, sigma_high_px=1.0), "sigma_low_px < sigma_high_px"),
    (lambda: MonotonicityOptions(n_dead=-1.0), "n_dead"),
    (lambda: MonotonicityOptions(class_slack=8), "class_slack"),
    (lambda: MonotonicityOptions(max_disp_px=0.0), "max_disp_px"),
    (lambda: MonotonicityOptions(min_length=1), "min_length"),
    (lambda: MonotonicityOptions(max_curvature_ratio=0.5), "max_curvature_ratio"),
    (lambda: MonotonicityOptions(polarity="white"), "polarity"),
    (lambda: MonotonicityOptions(predict="kalman"), "predict"),
    (lambda: MonotonicityOptions(flow_win_px=4), "flow_win_px"),
    (lambda: MonotonicityOptions(max_accel_px=0.0), "max_accel_px"),
    (lambda: KltOptions(max_accel_px=np.nan), "max_accel_px"),
    (lambda: KltOptions(block_size=4), "block_size"),
    (lambda: KltOptions(quality_level=1.5), "quality_level"),
    (lambda: KltOptions(max_fb_px=np.inf), "max_fb_px"),
    (lambda: track_klt([np.zeros((9, 9))], MonotonicityOptions()), "options must be KltOptions"),
])
def test_bad_options_raise_value_error(make, message):
    with pytest.raises(ValueError, match=message):
        make()


class _Terminal(io.StringIO):
    """A stderr that says it is a terminal (tqdm's disable=None draws only on one)."""

    def isatty(self):
        return True


def test_progress_bar_goes_to_stderr_on_a_terminal_only(capsys, monkeypatch):
    images, _ = blob_sequence(n_frames=3)
    track_monotonicity(images, progress=True)          # capsys' stderr is no terminal: no bar
    track_klt(images, progress=False)
    assert capsys.readouterr().err == ""
    terminal = _Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    track_monotonicity(images, progress=True)
    assert "monotonicity" in terminal.getvalue()


def test_score_of_a_known_corruption_of_the_truth_is_that_corruption():
    """Four true tracks over six frames, 50 px apart; found: track 0 with a known offset and
    jitter, track 1 switching onto track 2 for its last two frames, a spurious track, one on track
    3 for only half its frames (no majority: it follows nothing). Every field of the score is worked
    out by hand from that."""
    f = np.arange(6)
    true_uv = {k: np.c_[20.0 + 50 * k + 2.0 * f, 40.0 + 0.5 * f] for k in range(4)}
    truth = Tracks(np.tile(f, 4), np.repeat(np.arange(4), 6), np.concatenate([true_uv[k] for k in range(4)]))
    jitter = np.c_[np.where(f % 2 == 0, 0.1, -0.1), np.zeros(6)]
    offset_track = true_uv[0] + [0.3, 0.4] + jitter               # errors (0.4 | 0.2, 0.4) px
    switching = np.where((f >= 4)[:, None], true_uv[2], true_uv[1])
    spurious = np.c_[1000.0 + f, 1000.0 + f]
    half = np.where((f < 3)[:, None], true_uv[3], spurious + 500.0)
    found = Tracks(np.tile(f, 4), np.repeat([10, 11, 12, 13], 6),
                   np.concatenate([offset_track, switching, spurious, half]))
    score = score_tracks(found, truth)
    assert (score.n_found, score.n_matched, score.n_true) == (4, 2, 4)
    assert score.fraction_tracked == 0.5            # tracks 0 and 1; 2 and 3 only by minorities
    assert score.n_wrong_obs == 2                   # track 11's two frames on track 2
    assert score.mean_length == 6.0
    # rms over the 10 observations on their true point: 3 x (0.4^2 + 0.4^2) + 3 x (0.2^2 + 0.4^2)
    assert score.rms_px == pytest.approx(np.sqrt(1.56 / 10), rel=1e-12)
    # offset removed: the +-0.1 jitter of track 10 (6 x 0.01) over 5 + 3 degrees of freedom
    assert score.rms_offset_free_px == pytest.approx(np.sqrt(0.06 / 8), rel=1e-12)
    perfect = score_tracks(truth, truth)
    assert perfect.rms_px == 0.0 and perfect.fraction_tracked == 1.0 and perfect.n_wrong_obs == 0
