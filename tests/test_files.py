"""Atomic outputs get the mode of an ordinary new file (0666 less the umask), not mkstemp's 0600."""

import os
import stat

from calib.io import commit, stage_json
from reconstruct.output.export import write_all
from reconstruct.features.tracks import Tracks, write_tracks
from turntable_sim.tracks import atomic_bytes


def _expected_mode():
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def test_every_atomic_writer_gives_the_ordinary_file_mode(tmp_path):
    write_all(tmp_path, {"scan.json": "{}"})
    write_tracks(tmp_path / "tracks.csv", Tracks([0], [0], [[1.0, 2.0]]))
    commit({tmp_path / "calib.json": stage_json(tmp_path / "calib.json", {})})
    atomic_bytes(str(tmp_path / "truth.json"), b"{}")
    for name in ("scan.json", "tracks.csv", "calib.json", "truth.json"):
        assert _mode(tmp_path / name) == _expected_mode(), name
