"""Exports (reconstruct.output.export): PLY, COLMAP text model, nerfstudio transforms.json, atomic writing."""

import io
import json

import cv2
import numpy as np
import pytest
import trimesh

from reconstruct.output.export import (camera_to_world_opengl, colmap_text, export_files, hull_mesh_ply,
                                nerfstudio_transforms, write_all)
from reconstruct.geometry.rig import Camera
from reconstruct.scan.options import SfmOptions
from reconstruct.scan.sfm import reconstruct
from reconstruct.features.tracks import Tracks
from turntable_sim.presets import simulate


@pytest.fixture(scope="module")
def result():
    sim = simulate("object", "szeliski93-sphere", tracks_only=True, noise=0.0, step_deg=4.0, seed=4,
                   dist=(0.01, 0.0, 0.0, 0.0, 0.0))
    t, T = sim.tracks, sim.truth
    K = np.array(T["K"])
    camera = Camera(K[0, 0], (K[0, 2], K[1, 2]), tuple(T["q_cam_table"]), tuple(T["t"]),
                    k=(0.01, 0.0), image_size=tuple(T["image_size"]))
    res = reconstruct(Tracks(t[:, 0].astype(int), t[:, 1].astype(int), t[:, 2:4]), camera,
                      SfmOptions(mode="turntable", reject_sigma=None))
    assert res.usable
    return res


def parse_colmap(files):
    cam = files["cameras.txt"].splitlines()[-1].split()
    model, w, h, f, cx, cy, *k = cam[1], int(cam[2]), int(cam[3]), *map(float, cam[4:])
    lines = [ln for ln in files["images.txt"].splitlines() if not ln.startswith("#")]
    images = {}
    for head, pts in zip(lines[0::2], lines[1::2]):
        v = head.split()
        p2d = np.array(pts.split(), float).reshape(-1, 3)
        images[int(v[0])] = (np.array(v[1:5], float), np.array(v[5:8], float), v[9], p2d)
    points = {}
    for ln in files["points3D.txt"].splitlines():
        if ln.startswith("#"):
            continue
        v = ln.split()
        points[int(v[0])] = (np.array(v[1:4], float), np.array(v[8:], int).reshape(-1, 2))
    return (model, w, h, f, cx, cy, k), images, points


def test_colmap_model_reprojects_with_opencv_in_colmap_pixel_convention(result):
    (model, w, h, f, cx, cy, k), images, points = parse_colmap(colmap_text(result))
    assert model == "RADIAL" and (w, h) == tuple(result.camera.image_size)
    K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]])
    from scipy.spatial.transform import Rotation
    n_checked = 0
    for pid, (xyz, track) in points.items():
        for image_id, idx in track:
            q, t, _, p2d = images[image_id]
            assert int(p2d[idx, 2]) == pid
            rvec = Rotation.from_quat([*q[1:], q[0]]).as_rotvec()
            uv, _ = cv2.projectPoints(xyz[None], rvec, t, K, np.array([*k, 0.0, 0.0]))
            # zero-noise data: 1e-5 px is the LM stopping tolerance, far below the 0.5 px shift
            np.testing.assert_allclose(uv.ravel(), p2d[idx, :2], atol=1e-5)
            n_checked += 1
    assert n_checked == result.model.n_observations
    # the 2D points are ours shifted by half a pixel (corner origin)
    first = images[min(images)][3]
    ours = result.model.uv[result.model.iframe == 0]
    np.testing.assert_allclose(np.sort(first[:, 0]), np.sort(ours[:, 0] + 0.5))


def test_nerfstudio_poses_are_camera_to_world_in_opengl_axes(result):
    ns = nerfstudio_transforms(result)
    assert ns["camera_model"] == "OPENCV" and len(ns["frames"]) == result.model.n_frames
    xyz = result.points_xyz
    uv = result.model.project(result.params)
    for j, frame in enumerate(ns["frames"]):
        c2w = np.array(frame["transform_matrix"])
        p = (np.linalg.inv(c2w) @ np.c_[xyz, np.ones(len(xyz))].T).T[:, :3]
        assert np.all(p[:, 2] < 0)                       # OpenGL cameras look down -z
        x, y = p[:, 0] / -p[:, 2], -p[:, 1] / -p[:, 2]
        r2 = x * x + y * y
        d = 1 + ns["k1"] * r2 + ns["k2"] * r2 * r2
        u = ns["fl_x"] * x * d + ns["cx"] - 0.5
        v = ns["fl_y"] * y * d + ns["cy"] - 0.5
        sel = result.model.iframe == j
        np.testing.assert_allclose(np.c_[u, v][result.model.ipoint[sel]], uv[sel], atol=1e-9)


def test_camera_to_world_inverts_world_to_camera():
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation
    R = Rotation.random(3, random_state=1).as_matrix()
    t = rng.normal(size=(3, 3))
    c2w = camera_to_world_opengl(R, t)
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    w2c = np.zeros((3, 4, 4))
    w2c[:, :3, :3], w2c[:, :3, 3], w2c[:, 3, 3] = R, t, 1
    np.testing.assert_allclose(c2w @ flip @ w2c, np.broadcast_to(np.eye(4), (3, 4, 4)), atol=1e-12)


def test_ply_and_hull_round_trip_through_trimesh(result, tmp_path):
    files = export_files(result)
    assert {"scan.json", "points.ply", "hull.ply", "cameras.txt", "images.txt",
            "points3D.txt"} == set(files)      # transforms.json only with the images' paths
    names = [f"images/f{j}.png" for j in result.frame_ids]
    with_paths = export_files(result, frame_paths=names, mask_paths=names)
    frames = json.loads(with_paths["transforms.json"])["frames"]
    assert [f["file_path"] for f in frames] == names == [f["mask_path"] for f in frames]
    cloud = trimesh.load(io.BytesIO(files["points.ply"]), file_type="ply")
    np.testing.assert_allclose(np.asarray(cloud.vertices), result.points_xyz, atol=1e-5)  # float32
    mesh = trimesh.load(io.BytesIO(files["hull.ply"]), file_type="ply")
    assert mesh.is_watertight and len(mesh.vertices) <= len(result.points_xyz)
    assert hull_mesh_ply(np.c_[np.random.default_rng(0).normal(size=(20, 2)), np.zeros(20)]) is None
    scan = json.loads(files["scan.json"])
    assert len(scan["points"]) == result.model.n_points


def test_write_all_is_all_or_nothing(tmp_path):
    (tmp_path / "points.ply").write_bytes(b"old")
    with pytest.raises(TypeError):
        write_all(tmp_path, {"scan.json": "{}", "points.ply": b"new", "bad.txt": 12345})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["points.ply"]
    assert (tmp_path / "points.ply").read_bytes() == b"old"
    write_all(tmp_path, {"scan.json": "{}", "points.ply": b"new"})
    assert (tmp_path / "points.ply").read_bytes() == b"new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["points.ply", "scan.json"]
    # a name may hold one folder, created as needed; a failing set leaves no new folder
    with pytest.raises(TypeError):
        write_all(tmp_path, {"masks/a.png": b"x", "bad.txt": 1})
    assert not (tmp_path / "masks").exists()
    write_all(tmp_path, {"masks/a.png": b"x"})
    assert (tmp_path / "masks" / "a.png").read_bytes() == b"x"
    for bad in ("../x", "/tmp/x", "a/b/c"):
        with pytest.raises(ValueError, match="file names"):
            write_all(tmp_path, {bad: b"x"})
