"""A frame's draw calls without pyrender's per-frame Python: the :class:`DrawPlan` of one mesh.

pyrender's ``_forward_pass`` re-derives everything each frame (sorted nodes, camera matrices, ~25
uniform uploads, material and blend state per primitive, each call through PyOpenGL's wrappers):
measured at 512 px on the default head, 4.1-5.1 ms a frame against 3.5 ms for the same draws
issued directly, with identical pixels. Uniforms live in their GL programs, so after one pyrender
pass has set them (camera, model pose, material factors, sampler units) a frame needs only the
clear, one program/texture/VAO bind and one draw per primitive. The plan is valid while the camera,
viewport and the mesh's primitives stay as they were in that pass: the renderer drops it whenever
it changes one of them.

Opaque primitives are drawn with blending off (pyrender enables it with ``GL_ONE, GL_ZERO``, the
same result for more fragment work); ``BLEND`` materials with ``SRC_ALPHA, ONE_MINUS_SRC_ALPHA``
as pyrender does.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from typing import Any

#: pyrender's ProgramFlags.USE_MATERIAL (the flags its forward pass asks programs with)
_USE_MATERIAL = 1


@dataclass(frozen=True)
class _Call:
    program: int
    vao: int
    count: int
    texture: int | None
    double_sided: bool
    blend: bool


class DrawPlan:
    """The draw calls of ``mesh``'s primitives as the pyrender ``renderer`` set them up (call right
    after a pyrender forward pass drew the mesh with ``flags``); :meth:`draw` issues them."""

    def __init__(self, renderer: Any, mesh: Any, flags: Any) -> None:
        self.calls: list[_Call] = []
        for prim in mesh.primitives:
            program = renderer._get_primitive_program(prim, flags, _USE_MATERIAL)
            mat = prim.material
            tex = mat.baseColorTexture
            self.calls.append(_Call(program=int(program._program_id), vao=int(prim._vaid),
                                    count=int(prim.indices.size),
                                    texture=None if tex is None else int(tex._texid),
                                    double_sided=bool(mat.doubleSided), blend=mat.alphaMode == "BLEND"))

    def draw(self, background: Any) -> None:
        """Clear to ``background`` (RGBA floats) and draw every primitive; returns once GL has the
        commands (the caller waits with ``glFinish`` or reads the frame back)."""
        from OpenGL import GL as gl

        gl.glClearColor(*background)
        gl.glClear(gl.GL_COLOR_BUFFER_BIT | gl.GL_DEPTH_BUFFER_BIT)
        for c in self.calls:
            gl.glUseProgram(c.program)
            if c.texture is not None:
                gl.glActiveTexture(gl.GL_TEXTURE0)
                gl.glBindTexture(gl.GL_TEXTURE_2D, c.texture)
            if c.double_sided:
                gl.glDisable(gl.GL_CULL_FACE)
            else:
                gl.glEnable(gl.GL_CULL_FACE)
            if c.blend:
                gl.glEnable(gl.GL_BLEND)
                gl.glBlendFunc(gl.GL_SRC_ALPHA, gl.GL_ONE_MINUS_SRC_ALPHA)
            else:
                gl.glDisable(gl.GL_BLEND)
            gl.glBindVertexArray(c.vao)
            gl.glDrawElements(gl.GL_TRIANGLES, c.count, gl.GL_UNSIGNED_INT, ctypes.c_void_p(0))
        gl.glBindVertexArray(0)
        gl.glUseProgram(0)
        gl.glFlush()
