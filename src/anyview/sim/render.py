"""Offscreen RGB-D (and segmentation) rendering of one MuJoCo camera.

``mujoco.Renderer`` draws the scene once for colour and again for depth; we draw it once and
read both buffers, which halves the cost on a CPU (Mesa llvmpipe). Images come out in the
conventions of SPEC §3: row 0 at the top, depth as z-depth along the optical axis in metres.
"""

from __future__ import annotations

import atexit
import os
import threading
import weakref
from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np


def _backend() -> str:
    return os.environ.get("MUJOCO_GL", "glfw").lower()


def _gl_context(width: int, height: int):
    # mujoco.GLContext is fixed when mujoco is first imported; if that happened before
    # anyview set MUJOCO_GL (a user imported mujoco first), pick the backend ourselves.
    backend = _backend()
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        from mujoco.glfw import GLContext
    return GLContext(width, height)


class _SharedEglContext:
    """One EGL context per thread, shared by every renderer made in that thread.

    Each new EGL context costs Mesa's llvmpipe about 0.5 s of shader compilation before the first
    frame (a new ``MjrContext`` takes ~0.85 s on a fresh context, ~0.3 s on one that has drawn
    before), and a process that builds several environments one after another (a gallery of every
    task, an evaluation per checkpoint, a test run) paid it for each. EGL here is surfaceless
    (every renderer draws into its own ``MjrContext``'s offscreen framebuffer), so one context
    serves them all; a context is current in one thread at a time, hence one per thread. It
    outlives its renderers (the next one would pay the compilation again) and is freed at exit."""

    _lock = threading.Lock()
    # Keyed by the Thread object, held weakly: a finished thread's context goes with it, and a
    # later thread that reuses its id gets a context of its own.
    _by_thread: ClassVar[weakref.WeakKeyDictionary] = weakref.WeakKeyDictionary()

    @classmethod
    def acquire(cls):
        with cls._lock:
            thread = threading.current_thread()
            gl = cls._by_thread.get(thread)
            if gl is None:
                from mujoco.egl import GLContext

                gl = cls._by_thread[thread] = GLContext(1, 1)
            return gl

    @classmethod
    def free_all(cls) -> None:
        with cls._lock:
            for gl in list(cls._by_thread.values()):
                gl.free()
            cls._by_thread.clear()


@dataclass(frozen=True)
class RenderSettings:
    """What the renderer draws. The defaults are the fast, faithful choice measured in
    ``benchmarks/sim_speed.py``: same geometry, materials and lighting as robosuite, without
    the effects that cost most on a CPU rasteriser."""

    shadows: bool = False  # a second pass from each light: ~3.5x the frame time on llvmpipe
    reflections: bool = False  # mirrored table pass: ~2x; the table is barely reflective
    msaa_samples: int = 0  # 4x MSAA: ~1.5x; softens edges only
    visual_groups: tuple[int, ...] = (1, 2)  # robosuite: visual geoms in 1 (and 2); 0 is collision


_LIVE: weakref.WeakSet = weakref.WeakSet()
_CLOSE_AT_EXIT = False


def _close_all() -> None:
    # GL contexts left to the interpreter's teardown raise from EGL; free them first.
    for r in list(_LIVE):
        r.close()
    _SharedEglContext.free_all()


def _track(renderer: RgbdRenderer) -> None:
    global _CLOSE_AT_EXIT
    _LIVE.add(renderer)
    if not _CLOSE_AT_EXIT:
        # mujoco.egl registers eglTerminate when it makes its first context; exit handlers run
        # last-in first-out, so registering after that context frees ours while EGL still works.
        atexit.register(_close_all)
        _CLOSE_AT_EXIT = True


class RgbdRenderer:
    """Renders RGB + depth of one camera of ``model`` in a single pass."""

    def __init__(
        self, model: mujoco.MjModel, width: int, height: int, settings: RenderSettings | None = None, share_context: bool = True
    ):
        """``share_context``: draw on the thread's shared EGL context (the default; the same
        pixels, see :class:`_SharedEglContext`) rather than one of the renderer's own. Other GL
        backends always get their own (their contexts own a window or a fixed-size buffer)."""
        self.model = model
        self.width, self.height = int(width), int(height)
        self.settings = settings or RenderSettings()
        s = self.settings
        # These are read when the GL context is made; set them on the model first.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        model.vis.quality.offsamples = s.msaa_samples
        if s.shadows:  # robosuite's lights cast none by default
            model.light_castshadow[:] = 1
        self._shared = share_context and _backend() == "egl"
        self._gl = _SharedEglContext.acquire() if self._shared else _gl_context(self.width, self.height)
        self._gl.make_current()
        self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=4000)
        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[:] = 0
        for g in s.visual_groups:
            self._opt.geomgroup[g] = 1
        self._opt.sitegroup[:] = 0  # robosuite's sites (grip markers) are debug decor, not scene
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._depth = np.empty((self.height, self.width), dtype=np.float32)
        _track(self)

    def _draw(self, data: mujoco.MjData, camera_id: int, segment: bool) -> None:
        self._gl.make_current()
        # On a shared context another renderer's framebuffer may be bound: bind ours (the read
        # in mjr_readPixels follows con.currentBuffer, the draw follows the binding).
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._cam.fixedcamid = camera_id
        mujoco.mjv_updateScene(self.model, data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        flags = self._scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.settings.shadows and not segment
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = self.settings.reflections and not segment
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = segment
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = segment
        mujoco.mjr_render(self._rect, self._scene, self._ctx)

    def render(self, data: mujoco.MjData, camera_id: int) -> tuple[np.ndarray, np.ndarray]:
        """``(rgb uint8 [H,W,3], depth float32 [H,W] metres; inf where nothing was hit)``."""
        self._draw(data, camera_id, segment=False)
        mujoco.mjr_readPixels(self._rgb, self._depth, self._rect, self._ctx)
        return np.flipud(self._rgb).copy(), self._linear_depth(np.flipud(self._depth))

    def render_segmentation(self, data: mujoco.MjData, camera_id: int) -> np.ndarray:
        """Geom id per pixel (int32 [H,W]), -1 where no geom was hit."""
        self._draw(data, camera_id, segment=True)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._ctx)
        rgb = np.flipud(self._rgb).astype(np.int64)
        segid = rgb[..., 0] + (rgb[..., 1] << 8) + (rgb[..., 2] << 16)  # 0 = background
        lut = np.full(self._scene.ngeom + 1, -1, dtype=np.int32)
        for i in range(self._scene.ngeom):
            g = self._scene.geoms[i]
            if g.segid >= 0 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                lut[g.segid + 1] = g.objid
        return lut[np.clip(segid, 0, len(lut) - 1)]

    def _linear_depth(self, buf: np.ndarray) -> np.ndarray:
        # MuJoCo renders with reversed z (1 at the near plane, 0 at the far plane); undo
        # its perspective matrix in float64 to get metric z-depth along the optical axis.
        extent = self.model.stat.extent
        near = float(self.model.vis.map.znear * extent)
        far = float(self.model.vis.map.zfar * extent)
        zb = buf.astype(np.float64)
        with np.errstate(divide="ignore"):
            depth = near * far / (near + zb * (far - near))
        depth[zb <= 0.0] = np.inf  # the far plane: nothing there
        return depth.astype(np.float32)

    def close(self) -> None:
        if getattr(self, "_gl", None) is not None:
            self._gl.make_current()
        if getattr(self, "_ctx", None) is not None:
            self._ctx.free()
            self._ctx = None
        if getattr(self, "_gl", None) is not None:
            if not self._shared:  # the shared one stays for the thread's next renderer
                self._gl.free()
            self._gl = None

    def __del__(self) -> None:  # GL resources are not freed by the garbage collector
        try:
            self.close()
        except Exception:
            pass
