"""Rendering and encoding speed: frames per second for rendering alone, encoding alone and both
(render_mp4, 5-second utterance, idle behaviour on), at 256, 512 and 720 px, beside the same scene
drawn by the bare GL stack with no per-frame work (no vertex or texture update, no read-back: the
ceiling here); for the default clone's whole head and for a ~23k-triangle GLB avatar.

    PYOPENGL_PLATFORM=osmesa python3 benchmarks/render.py [--frames 250] [--sizes 256 512 720]
    python3 benchmarks/render.py --appearance-report   # texture PSNR of the default recipe instead

Prints the machine's load average before and after: the 2 CPU cores may be shared.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

# the test-only stand-ins (tests/standins.py: face, clone, trajectories)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=250, help="frames per measurement (250 = 5 s at 50 fps)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 512, 720])
    ap.add_argument("--texture", type=int, default=512, help="appearance texture size (texels)")
    ap.add_argument("--preset", default=None, help="x264 preset (default: lipsync's)")
    ap.add_argument("--model", type=Path, default=None, help="a clone directory (default: a demo clone)")
    ap.add_argument("--avatar-subdiv", type=int, default=5,
                    help="also time a GLB avatar (the tests' builder; icosphere subdivision 5 = ~23k "
                         "triangles); 0 skips it")
    ap.add_argument("--appearance-report", action="store_true",
                    help="build the default appearance model (512 px, 96 images) and print its PSNR report")
    args = ap.parse_args()
    if args.appearance_report:
        appearance_report(args.texture)
        return

    from lipsync.render import Renderer, render_mp4
    from lipsync.render.encode import DEFAULT_PRESET, open_writer
    from standins import Trajectories, demo_clone, syllables

    preset = args.preset or DEFAULT_PRESET
    print(f"cpus={os.cpu_count()} load={os.getloadavg()} PYOPENGL_PLATFORM="
          f"{os.environ.get('PYOPENGL_PLATFORM', 'osmesa (default)')} preset={preset}")
    t0 = time.perf_counter()
    if args.model:
        from lipsync.clone import load_clone

        clone = load_clone(args.model)
    else:
        clone = demo_clone(texture_size=args.texture, n_images=24, image_size=256)
    print(f"clone ready in {time.perf_counter() - t0:.1f} s: {len(clone.shape.mean)} vertices, "
          f"{len(clone.shape.triangles)} + {len(clone.appearance.mouth.triangles)} triangles, "
          f"texture {clone.appearance.size}^2, dynamic box {clone.appearance.patch_box()}")
    n = args.frames
    syn = syllables(n / 50.0)
    params = syn.frames
    rows = []
    with Renderer(args.sizes[0]) as r, tempfile.TemporaryDirectory() as tmp:
        for size in args.sizes:
            r.configure(size=size)
            list(r.frames(clone, params[:5]))  # context, scene, shaders
            st = r._state
            assert st is not None
            cs = st.scene_for(clone, r.options)

            def bare(count: int, st=st, cs=cs) -> float:
                from OpenGL import GL as gl

                t = time.perf_counter()
                for _ in range(count):
                    st.renderer._forward_pass(st.scene, st.pr.RenderFlags.FLAT |
                                              (0 if st.osmesa else st.pr.RenderFlags.OFFSCREEN))
                    gl.glFinish()
                return count / (time.perf_counter() - t)

            ceiling = r._pool.submit(lambda: bare(n)).result()
            t = time.perf_counter()
            frames = list(r.frames(clone, params))
            render_fps = n / (time.perf_counter() - t)
            path = Path(tmp) / "enc.mp4"
            w = open_writer(path, size, 50, n, None, preset=preset)
            t = time.perf_counter()
            for f in frames:
                w.send(f)
            w.close()
            encode_fps = n / (time.perf_counter() - t)
            del frames
            t = time.perf_counter()
            res = render_mp4(clone, Trajectories(params, 50.0), Path(tmp) / "both.mp4", size=size, fps=50,
                             renderer=r, preset=preset)
            both = time.perf_counter() - t
            rows.append((size, ceiling, render_fps, encode_fps, n / both, both, res.duration,
                         (Path(tmp) / "both.mp4").stat().st_size))
        if args.avatar_subdiv:
            rows += avatar_rows(r, clone, params, args, preset, Path(tmp))
    print(f"\n{'size':>5} {'GL ceiling':>11} {'render':>8} {'encode':>8} {'both':>8}   "
          f"{'both s':>7} {'x real time':>11} {'MP4 KB':>7}   (frames per second; {n} frames)")
    for size, ceil, ren, enc, bo, secs, dur, nbytes, *what in rows:
        label = what[0] if what else "default head"
        print(f"{size:>5} {ceil:>11.0f} {ren:>8.0f} {enc:>8.0f} {bo:>8.0f}   {secs:>7.2f} {dur / secs:>11.2f}"
              f" {nbytes / 1024:>7.0f}   {label}")
    for size, *_rest in rows:
        if size == 512:
            secs = _rest[4]
            label = _rest[7] if len(_rest) > 7 else "default head"
            print(f"{n / 50:.1f} s utterance at 512 px, 50 fps, {label}: rendered and encoded in "
                  f"{secs:.2f} s "
                  f"(target < {n / 100:.2f} s: {'met' if secs < n / 100 else 'NOT met'})")
    print(f"load={os.getloadavg()}")
    sys.stdout.flush()


def avatar_rows(r, clone, params, args, preset: str, tmp: Path) -> list[tuple]:
    """The same measurements for a GLB avatar with ARKit targets driven by ``clone``."""
    import numpy as np
    from glb_support import build_glb
    from lipsync.avatar import load_avatar
    from lipsync.render import render_mp4
    from lipsync.rigs import rigs_for
    from standins import Trajectories

    av = load_avatar(build_glb("arkit", head_subdiv=args.avatar_subdiv), "bench")
    rigs_for(clone)  # built once per clone (a render worker does it at start-up), not per render
    n = len(params)
    w = np.zeros((n, len(av.target_names)))
    w[:, av.arkit["jawOpen"]] = 0.5 + 0.5 * np.sin(np.arange(n) / 4.0)
    head = np.zeros((n, 3))
    head[:, 0] = 0.03 * np.sin(np.arange(n) / 30.0)
    out = []
    label = f"avatar, {av.n_triangles} triangles"
    for size in args.sizes:
        r.configure(size=size)
        list(r.avatar_frames(av, w[:5]))
        st = r._state

        def bare(count: int, st=st) -> float:
            from OpenGL import GL as gl

            st.avatar_scene_for(av, r.options)
            t = time.perf_counter()
            for _ in range(count):
                st.renderer._forward_pass(st.scene, st.pr.RenderFlags.FLAT |
                                          (0 if st.osmesa else st.pr.RenderFlags.OFFSCREEN))
                gl.glFinish()
            return count / (time.perf_counter() - t)

        ceiling = r._pool.submit(lambda: bare(n)).result()
        t = time.perf_counter()
        for _ in r.avatar_frames(av, w, head):
            pass
        render_fps = n / (time.perf_counter() - t)
        t = time.perf_counter()
        res = render_mp4(clone, Trajectories(params, 50.0), tmp / "avatar.mp4", size=size, fps=50,
                         renderer=r, preset=preset, avatar=av)
        both = time.perf_counter() - t
        out.append((size, ceiling, render_fps, float("nan"), n / both, both, res.duration,
                    (tmp / "avatar.mp4").stat().st_size, label))
    return out


def appearance_report(texture: int) -> None:
    """Held-out texture PSNR of :func:`build_default_appearance` on the stand-in shape model."""
    import json

    from lipsync.appearance import build_default_appearance
    from standins import sample_params, standin_shape_model

    t = time.perf_counter()
    model = build_default_appearance(standin_shape_model(), sample_params(200), texture_size=texture,
                                     image_size=texture)
    print(f"built in {time.perf_counter() - t:.1f} s (load {os.getloadavg()})")
    print(json.dumps(model.report, indent=1))


if __name__ == "__main__":
    main()
