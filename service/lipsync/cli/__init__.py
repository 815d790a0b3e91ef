"""The ``lipsync`` command line (typer). Each command group lives in its own module and registers
itself here; modules import their heavy dependencies inside the commands, so ``lipsync --help`` is
fast. Every command's :class:`~lipsync.errors.LipsyncError` becomes one message and exit status 2
in one place, :class:`._common.LipsyncGroup` (statuses: :mod:`._common`)."""

from __future__ import annotations

import os
import sys

import typer

from . import clone, control, render, serve
from ._common import LipsyncGroup, teardown_skipped

app = typer.Typer(no_args_is_help=True, add_completion=False, cls=LipsyncGroup,
                  help="Lip-sync from timed phonemes: train, synthesize, evaluate, render and serve.")
control.register(app)
clone.register(app)
render.register(app)
serve.register(app)


def main() -> None:
    try:
        app()
    except SystemExit as exc:
        if exc.code in (0, None) and teardown_skipped():
            # The command's files are closed and renamed into place; only buffered text is left.
            try:
                sys.stdout.flush()
                sys.stderr.flush()
            except (OSError, ValueError):
                raise exc from None  # a closed stream: the usual exit reports it
            os._exit(0)
        raise
