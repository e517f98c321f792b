"""Floor 3, scan: structure from motion of an unknown object from points and segments, its starts and
the ``turntable-scan`` command. Only a command imports it (docs/architecture.md)."""
