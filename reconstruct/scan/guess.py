"""The camera guess whatever the image's roll (issue 14).

Without a calibration the scan starts from ``Camera.guess``, whose turntable axis is the image's
vertical (the table's ``z`` projects up the image). A sequence whose axis lies sideways in the
image (the Middlebury ring: the object's up is the image's ``u``) is refused from that guess
(``behind_camera``). On a turntable every point moves along the image of a horizontal circle, so
the tracks' frame-to-frame displacements run mostly perpendicular to the image of the axis: their
principal direction gives the roll, up to the axis' sense.

:func:`solve_guessed` solves from the documented guess first and, when the verdict does not
call that usable, from the guess rolled so that its turntable's motion runs along the tracks'
principal direction, both senses of the axis; the first usable result is kept, else the first.
"""

from __future__ import annotations

import numpy as np

from reconstruct.features.tracks import Tracks
from reconstruct.geometry.rotations import quat_from_matrix, quat_to_matrix, rz
from reconstruct.geometry.rig import Camera
from reconstruct.scan.verdict import assess_points

#: a roll within this many degrees of one already tried is not tried again (the solve refines the
#: camera's pose: a start a few degrees off converges as well as the exact one)
SAME_ROLL_DEG = 20.0


def motion_direction_deg(tracks: Tracks) -> float:
    """Principal direction, degrees in ``[-90, 90)`` from the image's ``u`` axis towards ``v``, of
    the displacements of every track between consecutive frames (the eigenvector of their scatter
    matrix with the larger eigenvalue; 0 without a displacement)."""
    order = np.lexsort((tracks.frame, tracks.track))
    track, frame, uv = tracks.track[order], tracks.frame[order], tracks.uv[order]
    step = (track[1:] == track[:-1]) & (frame[1:] == frame[:-1] + 1)
    d = (uv[1:] - uv[:-1])[step]
    if not d.size:
        return 0.0
    v = np.linalg.eigh(d.T @ d)[1][:, 1]
    return float((np.degrees(np.arctan2(v[1], v[0])) + 90.0) % 180.0 - 90.0)


def rolled(camera: Camera, roll_deg: float) -> Camera:
    """``camera`` turned about its optical axis by ``roll_deg`` (the image turns with it: a
    direction at angle ``a`` from ``u`` goes to ``a + roll_deg``); the principal point, here the
    image centre, stays."""
    R_roll = rz(np.array([np.radians(roll_deg)]))[0]
    R = R_roll @ quat_to_matrix(np.asarray(camera.q_cam_table))
    return Camera(camera.f_px, camera.pp, tuple(quat_from_matrix(R)),
                  tuple(R_roll @ np.asarray(camera.t_cam_table)), camera.k, camera.image_size,
                  camera.source)


def guess_rolls_deg(tracks: Tracks) -> list:
    """The rolls tried, in order: 0 (the documented guess), then the tracks' principal direction in
    both senses, each left out within ``SAME_ROLL_DEG`` of one before."""
    phi = motion_direction_deg(tracks)
    rolls = [0.0]
    for r in (phi, phi + 180.0):
        r = (r + 180.0) % 360.0 - 180.0
        if all(abs((r - q + 180.0) % 360.0 - 180.0) > SAME_ROLL_DEG for q in rolls):
            rolls.append(r)
    return rolls


def solve_guessed(tracks: Tracks, camera: Camera, solve):
    """``solve(camera)`` from the guess ``camera`` rolled by each of :func:`guess_rolls_deg` in
    turn, until the verdict calls one usable.

    Parameters
    ----------
    tracks : the tracks (for the rolls); camera : the guess; solve : ``camera -> (SfmResult,
        extra)`` (e.g. :func:`reconstruct.scan.loop.reconstruct_closed`'s result and loop).

    Returns
    -------
    ((result, extra), verdict, tried): the usable solve, else the first; ``tried`` lists per roll
    ``{"roll_deg", "status"}``.
    """
    first, tried = None, []
    for roll in guess_rolls_deg(tracks):
        out = solve(rolled(camera, roll))
        verdict = assess_points(out[0])
        tried.append({"roll_deg": roll, "status": verdict.status})
        if verdict.usable:
            return out, verdict, tried
        first = first or (out, verdict)
    return first[0], first[1], tried
