"""Temporary files for atomic writing: created beside their destination, renamed into place.

``tempfile.mkstemp`` creates files readable by their owner only (mode 0600); an output renamed from
one would keep that. :func:`temp_beside` gives the temporary the mode an ordinary new file gets
(``0666`` less the umask), so a renamed output looks like any other file the user writes.
"""

from __future__ import annotations

import os
import tempfile


def _default_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def temp_beside(folder, prefix: str = ".tmp_", suffix: str = "") -> tuple[int, str]:
    """``(fd, path)`` of a new temporary file in ``folder`` with the ordinary file mode."""
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=folder)
    os.chmod(tmp, _default_mode())
    return fd, tmp
