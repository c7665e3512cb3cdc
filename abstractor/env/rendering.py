"""What a failed `Simulation.render` means: a GL context that cannot be made, a framebuffer too small
for the frame, or something else; shared by `abstractor render` and the frames of transfer."""

from __future__ import annotations

import re

from abstractor.errors import UsageError

# Words of the errors MuJoCo and PyOpenGL raise when no GL context can be made (EGL, OSMesa, GLFW).
_GL_CONTEXT = re.compile(
    r"\b(gl|egl\w*|glad\w*|glfw\w*|glx|osmesa|opengl|pyopengl|mujoco_gl|display)\b", re.I
)
# MuJoCo's Renderer refuses a frame larger than the model's offscreen buffer (`<global offwidth>`).
_FRAMEBUFFER = re.compile(r"offwidth|offheight|framebuffer (width|height)", re.I)


def _message(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def missing_gl_context(exc: BaseException) -> bool:
    """Whether `exc` says that no GL context could be made (and not that the frame is too large)."""
    message = _message(exc)
    return not _FRAMEBUFFER.search(message) and bool(_GL_CONTEXT.search(message))


def render_error(exc: BaseException, width: int, height: int) -> UsageError:
    """The error for a failed `Simulation.render(width, height)`, with a hint only where one applies.

    An offscreen framebuffer smaller than the frame (MuJoCo's default is 640 x 480) asks for a larger
    one in the model; a GL context that cannot be made asks for MUJOCO_GL; anything else has no hint.
    """
    message = _message(exc)
    if _FRAMEBUFFER.search(message):
        hint = (
            f"; the frame is {width} x {height}: give the model a larger offscreen buffer, "
            f'<visual><global offwidth="{width}" offheight="{height}"/></visual> in its MJCF '
            "(or model.vis.global_.offwidth / offheight before the Renderer is made)"
        )
    elif missing_gl_context(exc):
        hint = "; headless rendering needs MUJOCO_GL=egl or osmesa"
    else:
        hint = ""
    return UsageError(f"rendering failed ({message}){hint}")
