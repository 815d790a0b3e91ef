"""The ``lipsync`` command line (typer). Each command group lives in its own module and registers
itself here; modules import their heavy dependencies inside the commands, so ``lipsync --help`` is
fast. Every command's :class:`~lipsync.errors.LipsyncError` becomes one message and exit status 2
in one place, :class:`._common.LipsyncGroup` (statuses: :mod:`._common`)."""

from __future__ import annotations

import typer

from . import clone, control, render, serve
from ._common import LipsyncGroup

app = typer.Typer(no_args_is_help=True, add_completion=False, cls=LipsyncGroup,
                  help="Lip-sync from timed phonemes: train, synthesize, evaluate, render and serve.")
control.register(app)
clone.register(app)
render.register(app)
serve.register(app)


def main() -> None:
    app()
