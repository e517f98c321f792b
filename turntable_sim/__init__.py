"""turntable_sim: synthetic turntable sequences with exact ground truth (docs/turntable-sim.md).

Deliberately independent of ``reconstruct`` and ``calib``: numpy and opencv only (tqdm for the
progress bar). Modules:

* ``rig``: pinhole camera ``K [R|t]`` on a turntable, projected with ``cv2.projectPoints``.
* ``scenes``: dot-grid target, sphere / cube / can surfaces, line segments.
* ``conic``: plane homographies and exact ellipse centres of projected circles.
* ``render``: exact-geometry supersampled rendering.
* ``tracks``: synthetic tracks (noise, dropouts, outliers) and CSV writing.
* ``simulate``: one scene end to end; ``presets``: named setups and :func:`presets.simulate`.
* ``small_motion``: small-motion free-camera sequences of a textured sphere (direct factorisation).
* ``output``, ``cli``: the ``turntable-sim`` command; ``bench``: render-time benchmark.
"""
