"""Still background tracks (reconstruct.features.background) on a simulated turntable with a still
background (turntable-sim --background), through turntable-scan, and on the Oxford dinosaur."""

import json
from pathlib import Path

import numpy as np
import pytest

from reconstruct.features.background import drop_tracks, still_track_ids
from reconstruct.features.tracks import Tracks
from reconstruct.scan.cli import main as scan_main
from turntable_sim.cli import main as sim_main

DINO = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "oxford_dinosaur"
NOISE_PX = 0.3


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    """A textured sphere, 18 frames of 10 deg, 100 blobs, 20 still background tracks, 0.3 px."""
    out = tmp_path_factory.mktemp("bg") / "seq"
    assert sim_main(["object", "--preset", "textured-sphere", "--frames", "18", "--step", "10",
                     "--points", "100", "--background", "20", "--noise", str(NOISE_PX),
                     "--seed", "1", "--tracks-only", "--quiet", "--out", str(out)]) == 0
    return out


def read(seq):
    a = np.loadtxt(seq / "tracks.csv", delimiter=",", skiprows=1)
    return Tracks(a[:, 0].astype(int), a[:, 1].astype(int), a[:, 2:4]), json.loads(
        (seq / "truth.json").read_text())


def test_every_background_track_and_no_object_track_is_flagged(seq):
    tracks, truth = read(seq)
    assert truth["background_tracks"] == list(range(100, 120))
    flagged = still_track_ids(tracks, NOISE_PX)
    assert flagged.tolist() == truth["background_tracks"]
    kept = drop_tracks(tracks, flagged)
    assert set(kept.track.tolist()) == set(tracks.track.tolist()) - set(flagged.tolist())


def test_short_tracks_and_a_still_sequence_are_kept():
    frame = np.repeat(np.arange(6), 3)
    track = np.tile(np.arange(3), 6)
    uv = np.zeros((18, 2)) + 100.0
    uv[track == 1, 0] += 30.0 * frame[track == 1]            # one moving track: 30 px per frame
    t = Tracks(frame, track, uv)
    assert still_track_ids(t, 1.0).tolist() == [0, 2]        # 150 px of travel >= 16 * 5 px
    assert still_track_ids(t, 2.0).tolist() == []            # 150 px < 16 * 10 px: too little turn
    two = Tracks(frame[frame < 2], track[frame < 2], uv[frame < 2])
    assert still_track_ids(two, 1.0).tolist() == []          # 2 observations: too short to tell
    with pytest.raises(ValueError, match="noise_px"):
        still_track_ids(t, 0.0)


def test_the_scan_drops_the_background_and_fails_without_the_filter(seq, tmp_path):
    common = ["--calibration", str(seq / "truth.json"), "--sigma", str(NOISE_PX), "--quiet"]
    out = tmp_path / "scan"
    assert scan_main([str(seq / "tracks.csv"), "--out", str(out), *common]) == 0
    s = json.loads((out / "scan.json").read_text())
    a = np.array(s["angles_deg"], float)
    b = np.array(json.loads((seq / "truth.json").read_text())["angles_deg"])
    angle_rms_deg = float(np.sqrt(np.mean(((a - a[0]) - (b - b[0])) ** 2)))
    assert s["background_tracks_dropped"] == 20
    # measured 2026-12-20: 0.38 px RMS (0.3 px noise), angle error 0.06 deg RMS: bounds ~2x that
    assert s["rms_px"] < 0.6 and angle_rms_deg < 0.15
    # with the 20 still tracks kept the solve is refused (measured: status uncertain, exit 3, the
    # points' size 1.7e6 for a sphere of 100)
    kept = tmp_path / "kept"
    assert scan_main([str(seq / "tracks.csv"), "--out", str(kept), *common, "--keep-background"]) == 3
    # a refused scan keeps scan.json (usable false, the reasons) and exports nothing (issue 14)
    assert json.loads((kept / "scan.json").read_text())["usable"] is False
    assert not (kept / "points.ply").exists()


def test_the_dinosaur_loses_at_most_two_tracks():
    if not (DINO / "viff.xy").is_file():
        pytest.skip(f"Oxford dinosaur tracks not found at {DINO}")
    a = np.loadtxt(DINO / "viff.xy")
    track, frame = np.nonzero(a[:, 0::2] >= 0)
    tracks = Tracks(frame, track, np.c_[a[track, 2 * frame + 1], a[track, 2 * frame]])
    # black background: nothing is still; measured 2 of 4983 at 0.3 px (Oxford's median residual
    # is 0.21 px) and 1 at 1 px, each a short track at the top of the head, next to the axis
    for noise_px, most in ((0.3, 2), (1.0, 1)):
        assert len(still_track_ids(tracks, noise_px)) <= most
