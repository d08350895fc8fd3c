"""Physics simulation (the only owner of pybullet)."""

import os
import sys


def _import_pybullet_quietly() -> None:
    # pybullet prints its build banner from C straight to file descriptor 1 on import, which would
    # corrupt `--json -` output; send it to stderr instead.
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        import pybullet  # noqa: F401
    finally:
        os.dup2(saved, 1)
        os.close(saved)


_import_pybullet_quietly()
