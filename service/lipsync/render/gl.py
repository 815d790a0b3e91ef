"""Headless GL rendering of a clone's face with pyrender (OSMesa or EGL), unlit.

The appearance model's texture already carries the lighting (section 5 of Bailly et al. 2009: the
texture *is* the appearance), so the face is drawn with ``RenderFlags.FLAT``: colour = texture,
and the inner-mouth layers with their baked vertex colours.

Workarounds for pyrender (the ``pyrender2`` fork of 0.1.45) on these machines (docs/rendering.md):

- numpy 2 removed ``np.infty``, which pyrender 0.1.45 itself used for scene bounds (the fork uses
  ``np.inf``): we alias it to ``np.inf`` before importing pyrender, so an environment that still has
  0.1.45 works too (the alias is the same float; nothing else in numpy changes).
- pyrender keys its shader cache on ``OpenGL.contextdata.getContext()``, which under OSMesa is a new
  object at every call: a program is compiled (and leaked) every frame. Our cache drops the context
  from the key, which is sound because each pyrender ``Renderer`` (and so each cache) lives in one
  context only.
- frames are read straight from the OSMesa buffer with ``OSMESA_Y_UP = 0`` (top row first, no flip,
  no depth read-back); under EGL we read RGBA only and flip. Frames leave as fresh C-contiguous
  (S, S, 4) uint8 RGBA arrays, which ffmpeg takes as ``rgba`` without conversion.
- all GL calls run on one dedicated thread per :class:`Renderer`: a context must not be used from
  two threads (EGL fails with ``EGL_BAD_ACCESS``), while service requests arrive on many.
- vertex buffers are rewritten in place (``glBufferSubData``) and only the part of the texture that
  the articulation changes is re-uploaded (``glTexSubImage2D``), so a frame costs one draw.

Do not fork a process after it has created a :class:`Renderer` (the child hangs at its first
texture upload): create renderers inside worker processes.

(~560 lines: the GL state, its thread and the clone scene share one context; the avatar scene lives
in :mod:`.avatar_gl`.)
"""

from __future__ import annotations

import logging
import os
import queue
import threading
from collections.abc import Generator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, cast

import numpy as np

from ..appearance.camera import FRAMINGS, framing_camera
from ..appearance.head import head_for
from ..appearance.model import texture_level
from ..avatar import Avatar
from ..errors import FieldError, InvalidInput
from ..idle import IdleTrack, apply_pose, pose_weight, rotations
from .avatar_gl import AvatarScene, avatar_camera
from .options import DEFAULT_BACKGROUND, DEFAULT_FRAMING, DEFAULT_SIZE, RenderOptions, validate_options
from .plan import DrawPlan

_SENTINEL = object()
#: Clones whose GL objects stay uploaded at once.
MAX_SCENES = 4
#: Head rotation: pivot (mm, in the neck) and the heights (mm) over which the neck bends.
POSE_PIVOT = np.array([0.0, -95.0, -75.0])
POSE_SPAN = (-150.0, -60.0)
log = logging.getLogger(__name__)


def import_pyrender() -> Any:
    """Import pyrender headlessly (see the module docstring for why each step)."""
    # Must be decided before anything imports OpenGL; osmesa is the faster of the two here.
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    if "infty" not in np.__dict__:
        # pyrender 0.1.45 used np.infty, removed in numpy 2.0; np.inf is the same value.
        setattr(np, "infty", np.inf)  # noqa: B010
    from .lazy import defer_heavy_imports

    defer_heavy_imports()  # trimesh's package and pyrender's viewer: a second here (lazy.py)
    import pyrender

    return pyrender


def platform_name() -> str:
    return os.environ.get("PYOPENGL_PLATFORM", "osmesa")


def _stable_cache(pyrender: Any) -> Any:
    from pyrender.shader_program import ShaderProgramCache

    class StableProgramCache(ShaderProgramCache):  # type: ignore[misc]
        """pyrender's cache keyed without the (unstable under OSMesa) context object."""

        _stable: dict[Any, Any]

        def get_program(self, vertex_shader: str, fragment_shader: str, geometry_shader: str | None = None,
                        defines: dict[str, Any] | None = None) -> Any:
            key = (vertex_shader, fragment_shader, geometry_shader, tuple(sorted((defines or {}).items())))
            prog = self._stable.get(key)
            if prog is None:
                prog = super().get_program(vertex_shader, fragment_shader, geometry_shader, defines)
                self._stable[key] = prog
            return prog

        def clear(self) -> None:
            super().clear()
            self._stable = {}

    cache = StableProgramCache()
    cache._stable = {}
    return cache


class _CloneScene:
    """GL-side state for one clone: its mesh (face and mouth primitives), texture, interleaved
    buffers and upload buffer. Its mesh is a node of the renderer's one pyrender scene (pyrender
    keeps only the meshes of the scene it last drew in the context)."""

    def __init__(self, pr: Any, clone: Any, level: int = 0) -> None:
        from OpenGL import GL as gl

        # The texture at the resolution level that gives about one texel per screen pixel
        # (texture_level): the default head at 512 px computes and uploads 1/4 of the texels.
        shape, app = clone.shape, clone.appearance.reduced(level)
        self.level = level
        self.shape, self.app = shape, app
        k = len(shape.parameters)
        neutral = np.asarray(shape.reconstruct(np.zeros((1, k)))[0], np.float32)
        self.n_face = len(neutral)
        uv = np.asarray(shape.uv, np.float32)
        self.head = head_for(clone)
        tris = self.head.face_triangles
        sampler = pr.Sampler(magFilter=gl.GL_LINEAR, minFilter=gl.GL_LINEAR,
                             wrapS=gl.GL_CLAMP_TO_EDGE, wrapT=gl.GL_CLAMP_TO_EDGE)
        # RGBA, not RGB: llvmpipe takes RGBA sub-image uploads ~4x faster (0.14 vs 0.64 ms at 512 px).
        # Allocated empty and filled by upload_static(): given its source, pyrender would also build
        # mipmaps, which the GL_LINEAR sampler never reads, and llvmpipe's first glGenerateMipmap
        # compiles shaders for 0.15 s, on the first frame's path of every one-shot render.
        self.static = app.static_texture(alpha=True)
        self.texture = pr.Texture(source_channels="RGBA", width=self.static.shape[1],
                                  height=self.static.shape[0], sampler=sampler)
        face_mat = pr.MetallicRoughnessMaterial(baseColorTexture=self.texture,
                                                baseColorFactor=(1.0, 1.0, 1.0, 1.0),
                                                doubleSided=False)
        self.face = pr.Primitive(positions=neutral, texcoord_0=uv, indices=tris, material=face_mat)
        mouth = app.mouth
        mv = mouth.frame_vertices(neutral.astype(np.float64))
        mouth_mat = pr.MetallicRoughnessMaterial(baseColorFactor=(1.0, 1.0, 1.0, 1.0), doubleSided=True)
        self.mouth = pr.Primitive(positions=mv, color_0=mouth.colors, indices=mouth.triangles,
                                  material=mouth_mat)
        # Every head part faces outwards (head._orient): back faces are culled, half the raster work.
        head_mat = pr.MetallicRoughnessMaterial(baseColorFactor=(1.0, 1.0, 1.0, 1.0), doubleSided=False)
        hv = self.head.frame_vertices(neutral[None].astype(np.float64))[0]
        # Only the triangles some framing's camera can see the front of (WholeHead.front_triangles):
        # llvmpipe's cost here is per vertex and triangle, not per pixel.
        eyes = np.array([framing_camera(name, DEFAULT_SIZE).eye for name in FRAMINGS])
        self.head_prim = pr.Primitive(positions=hv, color_0=self.head.colors,
                                      indices=self.head.front_triangles(eyes), material=head_mat)
        self.face_data = np.ascontiguousarray(np.hstack([neutral, uv]), np.float32)
        self.mouth_data = np.ascontiguousarray(np.hstack([mv, mouth.colors]), np.float32)
        self.head_data = np.ascontiguousarray(np.hstack([hv, self.head.colors]), np.float32)
        # Head rotation weights (idle behaviour): the neck bends, the shoulders stay.
        self.w_face = pose_weight(neutral[:, 1], *POSE_SPAN).astype(np.float32)
        self.w_mouth = pose_weight(mouth.vertices[:, 1], *POSE_SPAN).astype(np.float32)
        self.w_head = pose_weight(self.head.vertices[:, 1], *POSE_SPAN).astype(np.float32)
        self.mesh = pr.Mesh([self.face, self.mouth, self.head_prim])
        self.node: Any = None
        self.box = app.patch_box()
        self.tex_size = app.size
        r0, r1, c0, c1 = self.box
        # Two upload buffers: the next frame's patch is computed into one (on the filler thread)
        # while the other is uploaded and drawn.
        self.upload_bufs = [np.full((max(r1 - r0, 0), max(c1 - c0, 0), 4), 255, np.uint8)
                            for _ in range(2)]
        # pyrender uploaded the texture bottom row first: write the patch flipped, straight from the
        # float product (one pass: cast, flip and RGBA packing).
        self.upload_views = [buf[::-1, :, :3] for buf in self.upload_bufs]

    def fill_texture(self, params: np.ndarray, slot: int = 0) -> None:
        """Compute the texture patch for ``params`` (K,) into upload buffer ``slot`` (CPU only and
        free of GL, so it runs on another thread while the GL thread draws the previous frame)."""
        if self.box[1] > self.box[0] and self.box[3] > self.box[2]:
            self.app.texture_patch(params, out=self.upload_views[slot])

    def upload_static(self) -> None:
        """Fill the texture with the clone's static texture (once its GL object exists), bottom
        row first as pyrender uploads a source."""
        from OpenGL import GL as gl

        gl.glBindTexture(gl.GL_TEXTURE_2D, self.texture._texid)
        gl.glPixelStorei(gl.GL_UNPACK_ALIGNMENT, 1)
        h, w = self.static.shape[:2]
        gl.glTexSubImage2D(gl.GL_TEXTURE_2D, 0, 0, 0, w, h, gl.GL_RGBA, gl.GL_UNSIGNED_BYTE,
                           cast(Any, np.ascontiguousarray(self.static[::-1])))
        gl.glBindTexture(gl.GL_TEXTURE_2D, 0)

    def upload(self, face: np.ndarray, mouth: np.ndarray, head: np.ndarray, slot: int = 0) -> None:
        """Write one frame's vertices (V, 3), (M, 3), (H, 3) and texture patch buffer ``slot`` into
        the GL objects (GL copies client memory before returning, so the buffer is free again after)."""
        from OpenGL import GL as gl

        self.head_data[:, :3] = head
        gl.glBindBuffer(gl.GL_ARRAY_BUFFER, self.head_prim._buffers[0])
        gl.glBufferSubData(gl.GL_ARRAY_BUFFER, 0, self.head_data.nbytes, self.head_data)

        self.face_data[:, :3] = face
        gl.glBindBuffer(gl.GL_ARRAY_BUFFER, self.face._buffers[0])
        gl.glBufferSubData(gl.GL_ARRAY_BUFFER, 0, self.face_data.nbytes, self.face_data)
        self.mouth_data[:, :3] = mouth
        gl.glBindBuffer(gl.GL_ARRAY_BUFFER, self.mouth._buffers[0])
        gl.glBufferSubData(gl.GL_ARRAY_BUFFER, 0, self.mouth_data.nbytes, self.mouth_data)
        gl.glBindBuffer(gl.GL_ARRAY_BUFFER, 0)
        r0, r1, c0, c1 = self.box
        if r1 > r0 and c1 > c0:
            # Rows r0..r1 of the texture image are GL rows S-r1..S-r0.
            gl.glBindTexture(gl.GL_TEXTURE_2D, self.texture._texid)
            gl.glPixelStorei(gl.GL_UNPACK_ALIGNMENT, 1)
            # PyOpenGL converts numpy arrays at run time through its array handlers, but its
            # annotations (4.0) list only sequences, buffers and ctypes data: the cast says so once.
            pixels = cast(Any, self.upload_bufs[slot])
            gl.glTexSubImage2D(gl.GL_TEXTURE_2D, 0, c0, self.tex_size - r1, c1 - c0, r1 - r0,
                               gl.GL_RGBA, gl.GL_UNSIGNED_BYTE, pixels)
            gl.glBindTexture(gl.GL_TEXTURE_2D, 0)


class _GLState:
    """The GL context and pyrender renderer; lives on (and is only touched from) the GL thread."""

    def __init__(self, options: RenderOptions) -> None:
        self.pr = import_pyrender()
        self.platform = platform_name()
        self.offscreen = self.pr.OffscreenRenderer(options.size, options.size)
        self.renderer = self.offscreen._renderer
        self.renderer._program_cache = _stable_cache(self.pr)
        self.osmesa = not self.offscreen._platform.supports_framebuffers()
        if not self.osmesa:
            self.renderer._read_main_framebuffer = self._read_rgba
        self.size = options.size
        # The active scene's draw calls once pyrender has drawn it (plan.py), and that scene.
        self.plan: DrawPlan | None = None
        self.plan_scene: Any = None
        self.scenes: dict[Any, tuple[Any, Any]] = {}
        self.levels: dict[tuple[int, str, int], int] = {}
        self.scene = self.pr.Scene(bg_color=(0, 0, 0, 1.0), ambient_light=(0, 0, 0))
        self.camera = self.pr.PerspectiveCamera(yfov=1.0, znear=100.0, zfar=3000.0, aspectRatio=1.0)
        self.cam_node = self.scene.add(self.camera)
        self._make_current()

    def set_options(self, options: RenderOptions, camera: Any = None) -> None:
        cam = framing_camera(options.framing, options.size) if camera is None else camera
        self.camera.yfov = cam.yfov
        self.camera.znear, self.camera.zfar = cam.znear, cam.zfar
        self.scene.set_pose(self.cam_node, cam.pose())
        self.scene.bg_color = np.array([*(c / 255.0 for c in options.background), 1.0])
        self.plan = None  # the camera's uniforms change: the next frame is drawn by pyrender

    def _activate(self, cs: Any, options: RenderOptions, camera: Any = None) -> Any:
        for _, other in self.scenes.values():
            other.mesh.is_visible = other is cs
        self.set_options(options, camera)
        return cs

    def _evict(self) -> None:
        while len(self.scenes) >= MAX_SCENES:
            self.scene.remove_node(self.scenes.pop(next(iter(self.scenes)))[1].node)

    def avatar_scene_for(self, avatar: Avatar, options: RenderOptions) -> AvatarScene:
        """The avatar's GL objects (uploaded on first use; shares the clones' cache of scenes)."""
        key = id(avatar)
        cam = avatar_camera(avatar, options.framing, options.size)
        hit = self.scenes.pop(key, None)
        if hit is not None and hit[0] is avatar:
            self.scenes[key] = hit
            return self._activate(hit[1], options, cam)  # type: ignore[no-any-return]
        if hit is not None:
            self.scene.remove_node(hit[1].node)
        self._evict()
        sc = AvatarScene(self.pr, avatar)
        sc.node = self.scene.add(sc.mesh)
        self.renderer._update_context(self.scene, self.pr.RenderFlags.FLAT)
        self.scenes[key] = (avatar, sc)
        return self._activate(sc, options, cam)  # type: ignore[no-any-return]

    def _make_current(self) -> None:
        self.offscreen._platform.make_current()
        if self.osmesa:
            from OpenGL import osmesa

            # Top row first in the buffer: no flip needed on read-back.
            osmesa.OSMesaPixelStore(osmesa.OSMESA_Y_UP, 0)

    def resize(self, size: int) -> None:
        if size == self.size:
            return
        plat = self.offscreen._platform
        if self.osmesa:
            from OpenGL import arrays

            # OSMesa can rebind the same context to a new buffer: shaders and textures survive.
            plat._buffer = arrays.GLubyteArray.zeros((size, size, 4))
        plat.viewport_width = plat.viewport_height = size
        self.plan = None
        self.offscreen.viewport_width = self.offscreen.viewport_height = size
        self.renderer.viewport_width = self.renderer.viewport_height = size
        self.size = size
        self._make_current()

    def _read_rgba(self, scene: Any, flags: Any) -> np.ndarray:
        from OpenGL import GL as gl

        r = self.renderer
        w, h = r._main_fb_dims
        gl.glBindFramebuffer(gl.GL_READ_FRAMEBUFFER, r._main_fb_ms)
        gl.glBindFramebuffer(gl.GL_DRAW_FRAMEBUFFER, r._main_fb)
        gl.glBlitFramebuffer(0, 0, w, h, 0, 0, w, h, gl.GL_COLOR_BUFFER_BIT, gl.GL_LINEAR)
        gl.glBindFramebuffer(gl.GL_READ_FRAMEBUFFER, r._main_fb)
        buf = gl.glReadPixels(0, 0, w, h, gl.GL_RGBA, gl.GL_UNSIGNED_BYTE)
        return np.ascontiguousarray(np.frombuffer(buf, np.uint8).reshape(h, w, 4)[::-1])

    def scene_for(self, clone: Any, options: RenderOptions) -> _CloneScene:
        """The clone's GL objects, uploaded on first use; the :data:`MAX_SCENES` most recently
        used clones stay uploaded (a service renders a few speakers in turn)."""
        level = self._level(clone, options)
        key = (id(clone), level)
        hit = self.scenes.pop(key, None)
        if hit is not None and hit[0] is clone.appearance:
            self.scenes[key] = hit  # most recent last
            return self._activate(hit[1], options)
        if hit is not None:
            self.scene.remove_node(hit[1].node)
        self._evict()
        cs = _CloneScene(self.pr, clone, level)
        cs.node = self.scene.add(cs.mesh)
        # Uploads the new clone's objects and frees those of the clones removed above.
        self.renderer._update_context(self.scene, self.pr.RenderFlags.FLAT)
        cs.upload_static()
        self.scenes[key] = (clone.appearance, cs)
        return self._activate(cs, options)

    def _level(self, clone: Any, options: RenderOptions) -> int:
        """The clone's texture level for this framing and size (at its neutral shape)."""
        key = (id(clone.appearance), options.framing, options.size)
        level = self.levels.get(key)
        if level is None:
            shape = clone.shape
            neutral = np.asarray(shape.reconstruct(np.zeros((1, len(shape.parameters))))[0])
            level = texture_level(neutral, shape.triangles, shape.uv, clone.appearance.size,
                                  framing_camera(options.framing, options.size))
            self.levels[key] = level
        return level

    def draw(self, cs: Any) -> np.ndarray:
        """Draw the scene and return the (S, S, 4) RGBA frame. (Under OSMesa the final ``glFlush``
        already waits for llvmpipe, so CPU work to overlap with a draw must run on another thread.)"""
        flags = self.pr.RenderFlags.FLAT
        if self.osmesa:
            from OpenGL import GL as gl

            if self.plan is not None and self.plan_scene is cs:
                self.plan.draw(self.scene.bg_color)
            else:
                # pyrender sets every uniform of the scene's programs; later frames reuse them.
                self.renderer._forward_pass(self.scene, flags)
                self.plan, self.plan_scene = DrawPlan(self.renderer, cs.mesh, flags), cs
            gl.glFinish()
            return np.array(self.offscreen._platform._buffer, dtype=np.uint8, copy=True)
        out: np.ndarray = self.renderer._forward_pass(self.scene, flags | self.pr.RenderFlags.OFFSCREEN)
        return out

    def close(self) -> None:
        self.scenes.clear()
        try:
            self.offscreen.delete()
        except Exception as exc:  # noqa: BLE001
            # pyrender's EGL platform terminates the display shared by every context of the
            # process, so a second renderer's teardown finds it gone: the context is freed anyway.
            log.debug("GL context teardown: %s", exc)


class _GLThread:
    """One daemon thread running submitted callables in order. Not a ThreadPoolExecutor: those are
    shut down before ``atexit`` handlers run, and the context must still be freed on its own thread
    from one (freeing it during interpreter teardown makes PyOpenGL print errors)."""

    def __init__(self) -> None:
        self._jobs: queue.Queue[tuple[Any, Future[Any]] | None] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="lipsync-gl", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            fn, fut = job
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn())
            except BaseException as exc:  # noqa: BLE001 - handed to the caller
                fut.set_exception(exc)

    def submit(self, fn: Any) -> Future[Any]:
        fut: Future[Any] = Future()
        self._jobs.put((fn, fut))
        return fut

    def shutdown(self) -> None:
        self._jobs.put(None)
        self._thread.join()


def _check_clone(clone: Any) -> None:
    missing = [name for name in ("shape", "appearance") if getattr(clone, name, None) is None]
    if missing:
        raise InvalidInput(f"the clone has no {' or '.join(missing)} model, so it cannot be rendered",
                           [FieldError(f"clone/{m}", "missing: rebuild it with `lipsync clone build`")
                            for m in missing])
    k = len(clone.shape.parameters)
    if len(clone.appearance.parameters) != k:
        raise InvalidInput("the clone's shape and appearance models have different parameters",
                           [FieldError("clone/appearance", f"{clone.appearance.parameters} vs "
                                                           f"{clone.shape.parameters}")])
    n_vertices = len(clone.shape.uv)
    mouth = clone.appearance.mouth
    if max(int(mouth.loop.max(initial=0)), int(mouth.carrier.max(initial=0))) >= n_vertices:
        raise InvalidInput("the appearance model's inner mouth was built for another mesh",
                           [FieldError("clone/appearance", f"mouth vertex indices exceed the shape "
                                                           f"model's {n_vertices} vertices")])


def _empty() -> Generator[np.ndarray, None, None]:
    yield from ()


class Renderer:
    """Draws a clone's face headlessly; owns one GL context, on its own thread.

    ``Renderer(size=512, framing="head", background=(r, g, b))``; reuse one per process across
    requests (GL objects of the last clone stay uploaded). :meth:`frames` yields (S, S, 4) uint8
    RGBA frames for parameter vectors (N, K); :meth:`render` one (S, S, 3) RGB frame. Invalid options
    raise :class:`lipsync.errors.InvalidInput`. Use as a context manager, or call :meth:`close`."""

    def __init__(self, size: int = DEFAULT_SIZE, framing: str = DEFAULT_FRAMING,
                 background: tuple[int, int, int] = DEFAULT_BACKGROUND) -> None:
        self._options = validate_options(size=size, framing=framing, background=background)
        self._pool = _GLThread()
        self._state: _GLState | None = None
        self._lock = threading.Lock()
        self._closed = False
        self._fill_pool: ThreadPoolExecutor | None = None

    def _filler(self) -> ThreadPoolExecutor:
        """The thread that computes texture patches (no GL) beside the GL thread."""
        if self._fill_pool is None:
            self._fill_pool = ThreadPoolExecutor(1, thread_name_prefix="lipsync-texture")
        return self._fill_pool

    @property
    def options(self) -> RenderOptions:
        return self._options

    def configure(self, *, size: int | None = None, framing: str | None = None,
                  background: tuple[int, int, int] | None = None) -> None:
        """Change options for the next frames (same context)."""
        o = self._options
        self._options = validate_options(size=o.size if size is None else size, fps=o.fps,
                                         framing=o.framing if framing is None else framing,
                                         background=o.background if background is None else background)

    def _gl(self, options: RenderOptions) -> _GLState:
        if self._state is None:
            self._state = _GLState(options)
        else:
            self._state._make_current()
        self._state.resize(options.size)
        return self._state

    def frames(self, clone: Any, params: np.ndarray, *, chunk: int = 32,
               depth: int = 6, options: RenderOptions | None = None,
               idle: IdleTrack | None = None) -> Generator[np.ndarray, None, None]:  # noqa: C901
        """Yield one (S, S, 4) uint8 RGBA frame per row of ``params`` (N, K). The GL thread runs up
        to ``depth`` frames ahead, so the caller (e.g. an encoder) works in parallel with it.
        ``idle`` (at least N frames; :func:`lipsync.idle.idle_track`) blinks the eyes, moves the
        gaze and turns the head; None keeps them still.
        ``options`` (validated) override the renderer's for this call only, so concurrent callers
        of a shared renderer cannot change each other's size or framing."""
        if self._closed:
            raise RuntimeError("the renderer is closed")
        _check_clone(clone)
        params = np.atleast_2d(np.asarray(params, np.float64))
        k = len(clone.shape.parameters)
        if params.shape[1] != k:
            raise InvalidInput(f"trajectories have {params.shape[1]} parameters, the clone {k}",
                               [FieldError("frames", f"expected (T, {k})")])
        if len(params) == 0:
            return _empty()
        if idle is not None and len(idle) < len(params):
            raise ValueError(f"the idle track has {len(idle)} frames, the trajectories {len(params)}")
        options = self._options if options is None else options

        def body(put: Any) -> None:
            st = self._gl(options)
            cs = st.scene_for(clone, options)
            mouth = clone.appearance.mouth
            # The next frame's texture patch is computed on the filler thread while this one is
            # drawn (numpy and ctypes release the GIL): 2.2 ms a frame at 512 px off the GL thread.
            pending = self._filler().submit(cs.fill_texture, params[0], 0)
            for start in range(0, len(params), chunk):
                p = params[start:start + chunk]
                face = np.asarray(clone.shape.reconstruct(p), np.float64)
                mv = mouth.frame_vertices(face)
                sl = slice(start, start + len(p))
                hv = cs.head.frame_vertices(face, None if idle is None else idle.blink[sl],
                                            None if idle is None else idle.gaze[sl])
                if idle is not None and np.any(idle.head[sl]):
                    rot = rotations(idle.head[sl])
                    face = apply_pose(face, rot, POSE_PIVOT, cs.w_face)
                    mv = apply_pose(mv, rot, POSE_PIVOT, cs.w_mouth)
                    hv = apply_pose(hv, rot, POSE_PIVOT, cs.w_head)
                face32 = face.astype(np.float32)
                for j in range(len(p)):
                    i = start + j
                    pending.result()
                    if i + 1 < len(params):
                        pending = self._filler().submit(cs.fill_texture, params[i + 1], (i + 1) % 2)
                    cs.upload(face32[j], mv[j], hv[j], i % 2)
                    if not put(st.draw(cs)):
                        pending.result()  # the filler must not write into a scene being dropped
                        return

        return self._stream(body, depth)

    def avatar_frames(self, avatar: Avatar, weights: np.ndarray, head: np.ndarray | None = None, *,
                      depth: int = 6,
                      options: RenderOptions | None = None) -> Generator[np.ndarray, None, None]:
        """Yield one (S, S, 4) uint8 RGBA frame of the caller's ``avatar`` per row of morph
        ``weights`` (N, K) (:func:`lipsync.avatar.avatar_weights`), its head turned by ``head``
        (N, 3) (yaw, pitch, roll rad; None: still); framed on its face (:func:`avatar_camera`)."""
        if self._closed:
            raise RuntimeError("the renderer is closed")
        w = np.atleast_2d(np.asarray(weights, np.float64))
        if w.shape[1] != len(avatar.target_names):
            raise ValueError(f"weights have {w.shape[1]} columns, "
                             f"the avatar {len(avatar.target_names)} targets")
        if len(w) == 0:
            return _empty()
        rot = None if head is None or not np.any(head) else rotations(np.asarray(head)[: len(w)])
        options = self._options if options is None else options

        def body(put: Any) -> None:
            st = self._gl(options)
            sc = st.avatar_scene_for(avatar, options)
            def pose(i: int) -> Any:
                return None if rot is None else rot[i]

            # Morphs, pose and lighting of the next frame on the filler thread while this one draws.
            pending = self._filler().submit(sc.frame, w[0], pose(0), 0)
            for i in range(len(w)):
                data = pending.result()
                if i + 1 < len(w):
                    pending = self._filler().submit(sc.frame, w[i + 1], pose(i + 1), (i + 1) % 2)
                sc.upload(data)
                if not put(st.draw(sc)):
                    pending.result()
                    return

        return self._stream(body, depth)

    def _stream(self, body: Any, depth: int) -> Generator[np.ndarray, None, None]:
        """Run ``body(put)`` on the GL thread (holding the renderer and one BLAS thread) and yield
        what it ``put``s, at most ``depth`` frames ahead; its exceptions are re-raised here."""
        out: queue.Queue[Any] = queue.Queue(maxsize=depth)
        cancel = threading.Event()

        def put(item: Any) -> bool:
            while not cancel.is_set():
                try:
                    out.put(item, timeout=0.1)
                    return True
                except queue.Full:
                    continue
            return False

        def produce() -> None:
            from threadpoolctl import threadpool_limits

            try:
                # One BLAS thread for the per-frame texture product: it is memory-bound, and a
                # multi-threaded BLAS fighting llvmpipe's threads (and ffmpeg) for 2 cores was
                # measured 10x slower. Note threadpool_limits is process-wide while it lasts.
                with self._lock, threadpool_limits(limits=1, user_api="blas"):
                    if body(put) is False:
                        return
                put(_SENTINEL)
            except BaseException as exc:  # handed to the consumer, which re-raises it
                put(exc)

        fut = self._pool.submit(produce)
        try:
            while True:
                item = out.get()
                if item is _SENTINEL:
                    break
                if isinstance(item, BaseException):
                    raise item
                yield item
        finally:
            cancel.set()
            fut.result()

    def prepare(self) -> Future[Any]:
        """Start creating the GL context (importing pyrender first) on the GL thread and return at
        once: a one-shot command overlaps it with its other start-up work. Draws nothing; the
        future holds the error of a failed start (the first frame raises it again)."""
        def init() -> None:
            with self._lock:
                self._gl(self._options)

        return self._pool.submit(init)

    def warm_up(self) -> None:
        """Create the GL context now (on the GL thread), so the first request does not pay for it."""
        self.prepare().result()

    def render(self, clone: Any, params: np.ndarray, idle: IdleTrack | None = None) -> np.ndarray:
        """One (S, S, 3) uint8 RGB frame for ``params`` (K,) (``idle``: its first frame's pose)."""
        gen = self.frames(clone, np.asarray(params, np.float64)[None], idle=idle)
        try:
            frame = next(gen)
        finally:
            gen.close()
        return np.ascontiguousarray(frame[..., :3])

    def close(self) -> None:
        """Free the GL context and stop the GL thread (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._state is not None:
            state = self._state
            def shut() -> None:
                state._make_current()
                state.close()

            self._pool.submit(shut).result()
            self._state = None
        self._pool.shutdown()
        if self._fill_pool is not None:
            self._fill_pool.shutdown()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
