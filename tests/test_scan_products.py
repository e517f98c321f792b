"""What turntable-scan hands on from images: coloured points, transforms.json whose paths resolve,
the COLMAP text model read back by pycolmap (where installed)."""

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from reconstruct.features.colour import NO_COLOUR, point_colours
from reconstruct.scan.cli import EXIT_BAD_INPUT, EXIT_OK, main, truth_for_tracker
from reconstruct.features.tracks import read_tracks
from turntable_sim.cli import main as sim_main


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    """A full turn of the textured sphere, 36 frames of 10 deg at 320x240 (supersample 2: ~4 s)."""
    out = tmp_path_factory.mktemp("seq") / "sphere"
    assert sim_main(["object", "--preset", "textured-sphere", "--frames", "36", "--step", "10",
                     "--image-size", "320x240", "--f", "1000", "--supersample", "2",
                     "--out", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def scans(seq, tmp_path_factory):
    """The scan twice: images named by relative path, and copied beside transforms.json."""
    root = tmp_path_factory.mktemp("scans")
    outs = {}
    for name, extra in (("relative", []), ("copied", ["--copy-images"])):
        outs[name] = root / name
        assert main([str(seq), "--out", str(outs[name]), "--calibration", str(seq / "truth.json"),
                     "--quiet", *extra]) == EXIT_OK
    return outs


def test_point_colour_is_the_median_over_frames():
    rng = np.random.default_rng(0)
    images = [np.full((8, 8, 3), (200, 100, 50), np.uint8) for _ in range(5)]
    images[2][:] = (0, 255, 0)                      # one frame disagrees (a highlight, a neighbour)
    frame = np.array([0, 1, 2, 3, 4, 0])
    point = np.array([0, 0, 0, 0, 0, 1])
    uv = rng.uniform(1, 6, (6, 2))
    used = np.array([True, True, True, True, True, False])
    colours = point_colours(images, frame, point, uv, 3, used)
    np.testing.assert_array_equal(colours[0], (200, 100, 50))
    np.testing.assert_array_equal(colours[1], NO_COLOUR)      # its only observation is not used
    np.testing.assert_array_equal(colours[2], NO_COLOUR)      # no observation at all
    with pytest.raises(ValueError, match="index the 5 images"):
        point_colours(images, frame + 1, point, uv, 3)


def test_points_ply_has_colours_from_the_images(scans, seq):
    ply = (scans["relative"] / "points.ply").read_bytes()
    header = ply[:ply.index(b"end_header")].decode()
    for name in ("red", "green", "blue"):
        assert f"property uchar {name}" in header
    rgb = np.asarray(trimesh.load(scans["relative"] / "points.ply").colors)[:, :3].astype(int)
    assert np.all(rgb[:, 0] == rgb[:, 1]) and np.all(rgb[:, 1] == rgb[:, 2])   # grey images
    # the tracks that follow a true blob (matched in the images) are dark (blob albedo 30 against
    # the surface's 215, shaded); the tracker's bright features (between blobs) are not matched
    truth = json.loads((seq / "truth.json").read_text())
    tracks = read_tracks(scans["relative"] / "tracks.csv")
    on_blob = np.isfinite(truth_for_tracker(tracks, truth, np.array(truth["points"]))[:, 0])
    track_ids = [p["track"] for p in json.loads((scans["relative"] / "scan.json").read_text())["points"]]
    matched = on_blob[track_ids]
    assert matched.sum() > 100
    assert np.all(rgb[matched, 0] < 100)
    points3d = (scans["relative"] / "points3D.txt").read_text().splitlines()[3].split()
    assert [int(c) for c in points3d[4:7]] == list(rgb[0])


@pytest.mark.parametrize("name", ["relative", "copied"])
def test_transforms_paths_resolve_from_the_json_folder(scans, seq, name):
    out = scans[name]
    ns = json.loads((out / "transforms.json").read_text())
    assert len(ns["frames"]) == 36
    for frame in ns["frames"]:
        path = out / frame["file_path"]
        assert path.is_file(), frame["file_path"]
        assert path.read_bytes() == (seq / Path(frame["file_path"]).name).read_bytes()
    assert (out / ns["ply_file_path"]).is_file()
    if name == "copied":
        assert ns["frames"][0]["file_path"] == "images/frame_000.png"


def test_copy_images_needs_images(seq, tmp_path, capsys):
    assert sim_main(["object", "--out", str(tmp_path / "t"), "--tracks-only", "--quiet"]) == 0
    code = main([str(tmp_path / "t" / "tracks.csv"), "--out", str(tmp_path / "o"), "--calibration",
                 str(tmp_path / "t" / "truth.json"), "--copy-images"])
    assert code == EXIT_BAD_INPUT and "--copy-images" in capsys.readouterr().err


def test_colmap_text_round_trips_through_pycolmap(scans, tmp_path):
    pycolmap = pytest.importorskip("pycolmap", reason="pycolmap is not installed (pip install "
                                   "'turntable-sfm[interop]'): the COLMAP round trip is not checked")
    out = scans["relative"]
    scan = json.loads((out / "scan.json").read_text())
    rec = pycolmap.Reconstruction(str(out))
    assert rec.num_images() == 36 and rec.num_points3D() == scan["n_points"]
    xyz = {p["track"] + 1: np.array(p["xyz"]) for p in scan["points"]}
    worst = 0.0
    for image in rec.images.values():
        for p2d in image.points2D:
            if p2d.has_point3D():
                np.testing.assert_array_equal(rec.points3D[p2d.point3D_id].xyz, xyz[p2d.point3D_id])
                # pycolmap's projection of the point lands on the observation within the fit's
                # residual (the model's own reprojection is checked in test_export)
                worst = max(worst, float(np.linalg.norm(image.project_point(rec.points3D[p2d.point3D_id].xyz)
                                                        - p2d.xy)))
    assert worst < 10 * scan["rms_px"] + 1.0      # 3-sigma-kept observations of a 0.1 px fit
    rec.write_text(str(tmp_path))                 # and it writes back what it read
    again = pycolmap.Reconstruction(str(tmp_path))
    assert again.num_points3D() == rec.num_points3D() and again.num_images() == rec.num_images()
    for pid, p in rec.points3D.items():
        np.testing.assert_array_equal(again.points3D[pid].xyz, p.xyz)
        np.testing.assert_array_equal(again.points3D[pid].color, p.color)


def test_surface_masks_and_loop_in_the_outputs(scans, seq):
    out = scans["relative"]
    scan = json.loads((out / "scan.json").read_text())
    surface = scan["surface"]
    assert surface["method"] == "visual_hull" and surface["watertight"] and surface["silhouettes"] == "segmented"
    mesh = trimesh.load(out / "mesh.ply")
    assert mesh.is_watertight and len(mesh.faces) == surface["faces"]
    assert np.asarray(mesh.visual.vertex_colors).shape == (len(mesh.vertices), 4)
    # the hull of a sphere of diameter 100 seen from 45 deg above: its equator is the sphere's
    # (the scan's frame is the truth's: the camera is known) to a few % of the radius
    r = np.linalg.norm(mesh.vertices, axis=1)
    equator = np.abs(mesh.vertices[:, 2]) < 15
    assert np.percentile(np.abs(r[equator] - 50.0), 90) < 2.5
    ns = json.loads((out / "transforms.json").read_text())
    for frame in ns["frames"]:
        assert (out / frame["mask_path"]).is_file()
    assert len(list((out / "masks").iterdir())) == 36
    # the turn passes 360 deg: blobs seen again are merged into their first track
    loop = scan["loop"]
    assert loop["tracks_merged"] > 20 and loop["frames_matched"] > 0
    assert abs(loop["closing_error_deg"]) < 2.0


def test_given_masks_are_used(scans, seq, tmp_path):
    out = tmp_path / "given"
    assert main([str(seq), "--out", str(out), "--calibration", str(seq / "truth.json"), "--quiet",
                 "--masks", str(scans["relative"] / "masks")]) == EXIT_OK
    assert json.loads((out / "scan.json").read_text())["surface"]["silhouettes"] == "given"


def test_masks_of_the_wrong_count_are_refused(seq, tmp_path, capsys):
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "a.png").write_bytes((seq / "frame_000.png").read_bytes())
    code = main([str(seq), "--out", str(tmp_path / "o"), "--calibration", str(seq / "truth.json"),
                 "--masks", str(tmp_path / "m")])
    assert code == EXIT_BAD_INPUT and "one per input image" in capsys.readouterr().err
