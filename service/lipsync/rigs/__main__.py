"""``python -m lipsync.rigs CLONE_DIR``: :func:`lipsync.rigs.main`."""

from . import main

main()
