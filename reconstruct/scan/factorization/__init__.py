"""Factorisation methods for structure from motion, as standalone estimators (issue 8).

* :mod:`.tomasi_kanade` -- points, orthographic / weak-perspective cameras (Tomasi & Kanade 1992).
* :mod:`.quan_kanade` -- lines, uncalibrated affine cameras (Quan & Kanade 1997).
* :mod:`.oliensis_werman` -- points and lines, calibrated perspective cameras with small motion
  (Oliensis & Werman 2000), with the bas-relief recomputation of its section 3.6.
* :mod:`.oliensis_werman_direct` -- the same from image intensities (section 3.4).
* :mod:`.oliensis_werman_projective` -- uncalibrated cameras through plane homographies (section 4).

Each method takes plain arrays and returns a result dataclass with a ``status``.

Import the functions from the submodules (``from reconstruct.scan.factorization.quan_kanade import
quan_kanade``): the package does not re-export them, since each main function shares its module's
name.
"""
