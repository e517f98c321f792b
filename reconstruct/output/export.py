"""Exports of a reconstruction: PLY point cloud (coloured) and its convex hull, COLMAP text model
and a nerfstudio-style ``transforms.json``.

Frames and pixels (docs/conventions.md, docs/turntable-scan.md):

* The world frame of every export is the **object frame** of the reconstruction (``z`` up along the
  turntable axis when the motion is a turntable).
* COLMAP and nerfstudio put the image origin at the top-left *corner* (the centre of the top-left
  pixel is ``(0.5, 0.5)``); this project puts it at the centre of that pixel. The exports therefore
  add ``0.5`` to the principal point and to every 2D point.
* COLMAP ``images.txt`` holds the world-to-camera pose (``QW QX QY QZ`` Hamilton, then ``T``) with
  OpenCV camera axes, exactly :meth:`ScanResult.cam_from_object`. nerfstudio's ``transform_matrix``
  is camera-to-world with OpenGL axes (``x`` right, ``y`` up, ``z`` back): ``[R^T | -R^T t]``
  with its ``y`` and ``z`` columns negated.

Every writer stages all its files as temporaries in the destination folder and renames them into
place only when all were written (:func:`write_all`), so a failure leaves no half-written output.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import trimesh

from reconstruct.output.files import temp_beside
from reconstruct.geometry import cameras
from reconstruct.geometry.rotations import quat_from_matrix

#: COLMAP / nerfstudio pixel origin minus ours (corner vs centre of the top-left pixel).
PIXEL_SHIFT = 0.5
#: COLMAP's unknown 3D point id in POINTS2D.
NO_POINT = -1


def _num(x) -> str:
    """Shortest exact decimal of a float (numpy scalars included)."""
    return repr(float(x))


def default_image_names(frame_ids) -> list[str]:
    """``frame_0000.png``-style names for frames without image files."""
    return [f"frame_{int(j):04d}.png" for j in frame_ids]


# -- content builders (pure: result -> text / bytes) ----------------------------------------------------

def _camera_line(model, params, image_size) -> str:
    """cameras.txt's line: the model's COLMAP camera (OpenCV's projection: its own model; P1/P2:
    RADIAL with distortion, else SIMPLE_PINHOLE), ``cx, cy`` moved to the corner origin."""
    w, h = image_size
    full = model.full_intrinsics(params)
    full[2:4] += PIXEL_SHIFT
    if model.projection == "opencv":
        name = model.camera_model
    else:
        name = "RADIAL" if np.any(full[4:6] != 0) else "SIMPLE_PINHOLE"
    values = cameras.params_from_full(name, full)
    return f"1 {name} {w} {h} " + " ".join(_num(v) for v in values)


def colmap_text(result, image_names=None, colors=None) -> dict[str, str]:
    """The COLMAP text model of an :class:`~reconstruct.scan.result.ScanResult`.

    Parameters
    ----------
    result : ScanResult, usable, with ``camera.image_size`` known.
    image_names : list of str, one per model frame (default :func:`default_image_names`).
    colors : (n_points, 3) uint8 RGB, default gray 128.

    Returns
    -------
    dict ``{"cameras.txt": ..., "images.txt": ..., "points3D.txt": ...}``. Image ids are frame
    ids + 1, point ids track ids + 1 (COLMAP ids start at 1); rejected observations are listed in
    POINTS2D with point id -1 and are not part of the tracks.
    """
    model, params = result.model, result.params
    if result.camera.image_size is None:
        raise ValueError("the COLMAP model needs the image size (give --image-size or a calibration)")
    names = default_image_names(result.frame_ids) if image_names is None else list(image_names)
    if len(names) != model.n_frames:
        raise ValueError(f"image_names must have one name per frame ({model.n_frames}), got {len(names)}")
    n_points = model.n_points
    colors = np.full((n_points, 3), 128, np.uint8) if colors is None else np.asarray(colors, np.uint8)
    if colors.shape != (n_points, 3):
        raise ValueError(f"colors must have shape ({n_points}, 3), got {colors.shape}")
    R, t = result.cam_from_object()
    uv = model.uv + PIXEL_SHIFT
    err = np.linalg.norm(result.residuals_px(), axis=1)
    used = ~result.rejected
    image_ids = result.frame_ids + 1
    point_ids = result.track_ids + 1

    cameras = ("# Camera list with one line of data per camera:\n"
               "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n# Number of cameras: 1\n"
               + _camera_line(model, params, result.camera.image_size) + "\n")

    order = np.lexsort((np.arange(model.n_observations), model.iframe))   # by frame, stable
    idx_in_image = np.empty(model.n_observations, np.int64)
    tracks_of_point = [[] for _ in range(n_points)]
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
             "#   POINTS2D[] as (X, Y, POINT3D_ID)",
             f"# Number of images: {model.n_frames}, mean observations per image: "
             f"{model.n_observations / model.n_frames:.6g}"]
    starts = np.searchsorted(model.iframe[order], np.arange(model.n_frames + 1))
    for j in range(model.n_frames):
        obs = order[starts[j]:starts[j + 1]]
        idx_in_image[obs] = np.arange(obs.size)
        q = quat_from_matrix(R[j])
        lines.append(" ".join([str(image_ids[j]), *map(_num, q), *map(_num, t[j]), "1", names[j]]))
        pid = np.where(used[obs], point_ids[model.ipoint[obs]], NO_POINT)
        lines.append(" ".join(f"{_num(uv[k, 0])} {_num(uv[k, 1])} {p}" for k, p in zip(obs, pid)))
        for k in obs[used[obs]]:
            tracks_of_point[model.ipoint[k]].append((image_ids[j], idx_in_image[k]))
    images = "\n".join(lines) + "\n"

    point_err = np.bincount(model.ipoint[used], err[used], n_points) / np.maximum(
        np.bincount(model.ipoint[used], minlength=n_points), 1)
    plines = ["# 3D point list with one line of data per point:",
              "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
              f"# Number of points: {n_points}"]
    for i in range(n_points):
        x, y, z = params.points[i]
        track = " ".join(f"{im} {ix}" for im, ix in tracks_of_point[i])
        plines.append(f"{point_ids[i]} {_num(x)} {_num(y)} {_num(z)} {colors[i, 0]} {colors[i, 1]} "
                      f"{colors[i, 2]} {_num(point_err[i])} {track}".rstrip())
    return {"cameras.txt": cameras, "images.txt": images, "points3D.txt": "\n".join(plines) + "\n"}


def camera_to_world_opengl(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``(n, 4, 4)`` camera-to-world matrices with OpenGL camera axes from world-to-camera
    ``R (n, 3, 3)``, ``t (n, 3)`` with OpenCV axes (``p_cam = R p_world + t``)."""
    n = R.shape[0]
    out = np.zeros((n, 4, 4))
    out[:, :3, :3] = np.transpose(R, (0, 2, 1))
    out[:, :3, 3] = -np.einsum("jba,jb->ja", R, t)
    out[:, 3, 3] = 1.0
    out[:, :3, 1:3] *= -1.0            # OpenCV (y down, z forward) -> OpenGL (y up, z back)
    return out


def nerfstudio_transforms(result, image_names=None, ply_name: str | None = "points.ply",
                          mask_names=None) -> dict:
    """A nerfstudio ``transforms.json`` dict: shared OPENCV intrinsics (corner pixel origin) and
    one ``{"file_path", "transform_matrix"}`` per frame (camera-to-world, OpenGL axes).

    ``image_names`` and ``mask_names`` (one per model frame) are the paths written as
    ``file_path`` and ``mask_path``: nerfstudio reads them relative to the json's folder."""
    model, params = result.model, result.params
    if result.camera.image_size is None:
        raise ValueError("transforms.json needs the image size (give --image-size or a calibration)")
    names = default_image_names(result.frame_ids) if image_names is None else list(image_names)
    K = model.K(params)
    full = dict(zip(cameras.FULL, model.full_intrinsics(params)))
    R, t = result.cam_from_object()
    c2w = camera_to_world_opengl(R, t)
    w, h = result.camera.image_size
    out = {"camera_model": "OPENCV", "fl_x": float(K[0, 0]), "fl_y": float(K[1, 1]),
           "cx": float(K[0, 2] + PIXEL_SHIFT), "cy": float(K[1, 2] + PIXEL_SHIFT), "w": int(w), "h": int(h),
           **{name: float(full[name]) for name in ("k1", "k2", "k3", "p1", "p2")},
           "frames": [{"file_path": name, "transform_matrix": m.tolist(), "frame_id": int(fid)}
                      for name, m, fid in zip(names, c2w, result.frame_ids)]}
    if mask_names is not None:
        for frame, mask in zip(out["frames"], mask_names):
            frame["mask_path"] = mask
    if ply_name:
        out["ply_file_path"] = ply_name
    return out


def point_cloud_ply(xyz: np.ndarray, colors=None) -> bytes:
    """Binary PLY of a point cloud through trimesh; ``colors`` (n, 3) uint8 optional."""
    cloud = trimesh.PointCloud(np.asarray(xyz, float),
                               colors=None if colors is None else np.c_[colors, np.full(len(xyz), 255)])
    return cloud.export(file_type="ply")


def hull_mesh_ply(xyz: np.ndarray) -> bytes | None:
    """Binary PLY of the convex hull of the points (trimesh), or None when the points span no
    volume (fewer than 4, or all on a plane). The hull is the mesh a convex object allows; a
    non-convex object (the dinosaur) gets its hull, not its surface."""
    xyz = np.asarray(xyz, float)
    if len(xyz) < 4:
        return None
    centred = xyz - xyz.mean(0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[2] <= 1e-9 * sv[0]:
        return None
    return trimesh.PointCloud(xyz).convex_hull.export(file_type="ply")


# -- writing ------------------------------------------------------------------------------------------

def write_all(out_dir, files: dict) -> list[Path]:
    """Write ``{name: str | bytes}`` into ``out_dir`` atomically as a set: every file goes to a
    temporary beside its destination first; only when all are written are they renamed into place.
    A name is a file name or ``folder/file name`` (e.g. ``masks/frame_000.png``); the folder is
    created in ``out_dir`` as needed.

    Returns the final paths. On any error the temporaries (and folders this call created) are
    removed and nothing is replaced.
    """
    out = Path(out_dir)
    if not out.is_dir():
        raise ValueError(f"output folder {out} does not exist")
    staged, created = {}, []
    try:
        for name, content in files.items():
            parts = Path(name).parts
            if not 1 <= len(parts) <= 2 or any(p in ("", ".", "..") for p in parts) or Path(name).is_absolute():
                raise ValueError(f"export names must be file names or folder/file names, got {name!r}")
            folder = out / parts[0] if len(parts) == 2 else out
            if not folder.is_dir():
                folder.mkdir()
                created.append(folder)
            fd, tmp = temp_beside(folder, suffix="_" + parts[-1])
            staged[out / name] = tmp
            with os.fdopen(fd, "wb") as f:
                f.write(content.encode() if isinstance(content, str) else content)
        for final, tmp in staged.items():
            os.replace(tmp, final)
    except BaseException:
        for tmp in staged.values():
            if os.path.exists(tmp):
                os.unlink(tmp)
        for folder in created:
            if folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()
        raise
    return list(staged)


def export_files(result, image_names=None, colors=None, frame_paths=None, mask_paths=None,
                 scan: dict | None = None) -> dict:
    """Every export of a usable result as ``{file name: content}``.

    ``scan.json`` (``scan``, default ``result.to_json()``), ``points.ply`` (coloured with
    ``colors``), ``hull.ply`` (the points' convex hull, when they span a volume), the COLMAP text
    model (when the image size is known; ``image_names`` are its image names), and
    ``transforms.json`` when the image size and ``frame_paths`` are known: ``frame_paths`` and
    ``mask_paths`` (one per model frame) are its ``file_path`` / ``mask_path``, relative to the
    output folder, so the json is only written where the images are there to be found. The
    surface (``mesh.ply``) and the masks come from :mod:`reconstruct.surface`.
    """
    if not result.usable:
        raise ValueError(f"the reconstruction is not usable ({result.status}): nothing to export")
    scan = result.to_json() if scan is None else scan
    files = {"scan.json": json.dumps(scan, indent=1, allow_nan=False) + "\n",
             "points.ply": point_cloud_ply(result.points_xyz, colors)}
    hull = hull_mesh_ply(result.points_xyz)
    if hull is not None:
        files["hull.ply"] = hull
    if result.camera.image_size is not None:
        files.update(colmap_text(result, image_names, colors))
        if frame_paths is not None:
            files["transforms.json"] = json.dumps(nerfstudio_transforms(
                result, frame_paths, mask_names=mask_paths), indent=1) + "\n"
    return files
