"""`lipsync serve`: REST (uvicorn) and gRPC over one loaded set of clones.

Options override the ``LIPSYNC_*`` environment (:class:`lipsync.settings.Settings`). SIGTERM or SIGINT
stops accepting, lets the requests in flight finish (``drain_timeout``), stops the render workers and
exits 0.
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading
from collections.abc import Collection
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

if TYPE_CHECKING:
    from ..errors import LipsyncError


def register(app: typer.Typer) -> None:
    """Add this group's commands to ``app``."""
    app.command("serve")(serve)


def serve(
    models: Annotated[
        Path | None,
        typer.Option(
            "--models",
            help="clone directory, or a directory of clones "
            # Starts with a capital as the other options' hints do: rich takes "[lowercase...]" as markup.
            "[LIPSYNC_MODELS; models/ of the repository]",
        ),
    ] = None,
    speaker: Annotated[
        str | None, typer.Option("--speaker", help="default speaker id [LIPSYNC_SPEAKER]")
    ] = None,
    host: Annotated[str | None, typer.Option("--host", help="bind address [LIPSYNC_HOST; 127.0.0.1]")] = None,
    port: Annotated[int | None, typer.Option("--port", help="REST port [LIPSYNC_PORT; 8000]")] = None,
    grpc_port: Annotated[
        int | None,
        typer.Option("--grpc-port", help="gRPC port, 0 = any free port, -1 = off [LIPSYNC_GRPC_PORT; 50051]"),
    ] = None,
    workers: Annotated[
        int | None, typer.Option("--workers", help="render worker processes [LIPSYNC_WORKERS; 1]")
    ] = None,
    log_level: Annotated[str, typer.Option("--log-level", help="uvicorn log level")] = "info",
) -> None:
    """Serve the clones over REST and gRPC (docs/service.md). A bad setting, a clone that fails
    ``lipsync clone check`` or a port that cannot be bound: every fault on stderr, exit status 2."""
    from ..errors import LipsyncError
    from ..settings import load_settings

    given: dict[str, Any] = {
        "models": models,
        "speaker": speaker,
        "host": host,
        "port": port,
        "grpc_port": grpc_port,
        "workers": workers,
    }
    options = {k: v for k, v in given.items() if v is not None}
    try:
        run(load_settings(**options), log_level=log_level, options=options)
    except LipsyncError as exc:
        typer.echo(f"lipsync serve: {exc}", err=True)
        raise typer.Exit(2) from None


def _cannot_bind(field: str, options: Collection[str], address: str, why: str) -> LipsyncError:
    from ..errors import FieldError, InvalidInput
    from ..settings import setting_name

    name = setting_name(field, options)
    return InvalidInput(f"cannot listen on {address} ({name})", [FieldError(name, why)])


def seed_numba_cache() -> bool:
    """Copy the compiled kernels of ``$LIPSYNC_NUMBA_SEED`` (a numba cache made when the image was
    built) into an empty or missing ``$NUMBA_CACHE_DIR``, so that a container whose ``/tmp`` is fresh
    at every start loads the kernels (under a second) instead of compiling them (several). numba
    needs a writable cache folder, so it cannot read the image's read-only copy itself; a seed it
    finds stale (another CPU, other sources) it simply recompiles. Returns whether it copied."""
    import shutil

    seed, cache = os.environ.get("LIPSYNC_NUMBA_SEED"), os.environ.get("NUMBA_CACHE_DIR")
    if not seed or not cache or not os.path.isdir(seed):
        return False
    if os.path.isdir(cache) and os.listdir(cache):
        return False
    try:
        shutil.copytree(seed, cache, dirs_exist_ok=True)
    except OSError as exc:  # a cache that cannot be written: numba compiles, as without a seed
        print(f"lipsync: numba cache not seeded ({exc})", file=sys.stderr, flush=True)
        return False
    return True


def warm_phonology() -> None:
    """Load PanPhon's tables (:func:`lipsync.phonology.warm_up`) beside the listener, then freeze
    them out of the collector as the start-up objects are. Not before the listener: they take
    3.1-3.4 s on 2 slow cores (pandas' import and the feature table) and trajectories never need
    them; a non-English request that arrives first loads them itself (the loaders are
    ``lru_cache``'d: at worst both threads build them once)."""
    from ..phonology import warm_up

    try:
        warm_up()
    except Exception as exc:  # a broken PanPhon install: said once here, and by each request it fails
        print(f"lipsync: PanPhon's tables did not load ({type(exc).__name__}: {exc})", file=sys.stderr,
              flush=True)
        return
    gc.freeze()


def run(settings: Any, log_level: str = "info", options: Collection[str] = ()) -> None:
    """Build the service (refusing clones that fail their check), start gRPC, run uvicorn until a
    signal, then drain both and stop the render pool. ``options``: the settings given on the command
    line, to name them as written in an error. A port that cannot be bound raises
    :class:`~lipsync.errors.InvalidInput`."""
    import uvicorn
    from threadpoolctl import threadpool_limits

    from ..api.grpc import GrpcServer
    from ..api.http import create_app
    from ..api.http.edge import raise_open_file_limit, uvicorn_options
    from ..core import LipsyncService

    # The server's linear algebra is per request and small (a sentence's MLPG); OpenBLAS threads only
    # spin against the event loop and the load on the other core (docs/service.md, "Benchmarks").
    # Render workers are spawned processes and keep their own setting.
    threadpool_limits(limits=1, user_api="blas")
    seed_numba_cache()
    service = LipsyncService(settings)
    grpc_server = None
    if settings.grpc_port >= 0:
        address = f"{settings.host}:{settings.grpc_port}"
        try:
            grpc_server = GrpcServer(service, settings.host, settings.grpc_port).start()
        except RuntimeError as exc:  # grpcio's "Failed to bind": in use, or not this host's address
            service.close(wait=True)
            raise _cannot_bind("grpc_port", options, address, f"gRPC cannot bind {address}: the port is "
                               f"in use or the host is not this machine's ({exc})") from None
        print(f"lipsync: gRPC on {settings.host}:{grpc_server.port}", file=sys.stderr, flush=True)
    raise_open_file_limit(settings.max_connections + 1024)
    config = uvicorn.Config(
        create_app(service),
        host=settings.host,
        port=settings.port,
        log_level=log_level,
        timeout_graceful_shutdown=max(1, int(settings.drain_timeout)),
        access_log=False,
        **uvicorn_options(settings),  # the edge's timeouts and limits (lipsync.api.http.edge)
    )
    server = uvicorn.Server(config)
    # Everything loaded so far (clones, PanPhon's tables, the frameworks) lives as long as the
    # process: frozen out of the collector, a full collection during a large request no longer
    # walks it (it held the GIL 0.2 s, every request waiting: issue 19, attack 1).
    gc.collect()
    gc.freeze()
    threading.Thread(target=warm_phonology, name="lipsync-phonology", daemon=True).start()

    # uvicorn replays a captured signal after it stops; these handlers absorb that replay so the
    # process can still drain gRPC and the render pool and exit 0.
    stopping = threading.Event()

    def _absorb(sig: int, frame: object) -> None:
        stopping.set()

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, _absorb)

    def _watch() -> None:
        # Drain gRPC at the same time as uvicorn drains HTTP.
        while not (server.should_exit or stopping.is_set()):
            stopping.wait(0.2)
        # the renders still queued are cancelled just before the grace runs out (their callers get
        # 503 / UNAVAILABLE and retry elsewhere) rather than cut off by the shutdown
        service.begin_drain(settings.drain_timeout)
        if grpc_server is not None:
            grpc_server.stop(settings.drain_timeout)

    watcher = threading.Thread(target=_watch, name="lipsync-drain", daemon=True)
    watcher.start()
    try:
        server.run()
    except SystemExit:
        # uvicorn logs a bind failure ("address already in use") and exits before it has started
        if server.started:
            raise
        address = f"{settings.host}:{settings.port}"
        raise _cannot_bind("port", options, address, f"HTTP cannot bind {address}: the port is in use "
                           "or the host is not this machine's (see the error above)") from None
    finally:
        stopping.set()
        watcher.join(settings.drain_timeout + 5)
        service.close(wait=True)
    print("lipsync: stopped", file=sys.stderr, flush=True)
