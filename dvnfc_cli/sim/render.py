"""Offscreen RGB-D rendering of the UAV cameras (EGL; Mesa llvmpipe on a CPU-only machine).

Two routes give the same images:
- `context` (default, faster): our own MjrContext; one `mjr_render` and one `mjr_readPixels`
  reading colour and depth together; the depth buffer is converted to metres here;
- `renderer`: `mujoco.Renderer`, which needs one render for colour and one for depth.
`benchmarks/bench_render.py` measures both.

Depth is the optical z in metres (what an RGB-D sensor reports, not the range along the ray);
pixels beyond `camera.max_depth_m` (and the sky) read 0, i.e. invalid.

With `threaded=True` every GL call runs on one render thread of its own (MuJoCo releases the GIL
while it renders and reads pixels): `submit` returns a future, so the closed loop runs one
UAV's onboard stack while the next UAV's camera renders. Mesa's llvmpipe rasterises in the
calling thread here (`LP_NUM_THREADS=0` unless set): on this 2-core machine, busy as it is in
the loop, its own worker threads were slower (2.0 vs 1.65 ms a frame) and compete with the loop
for the other core.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

from concurrent.futures import Future, ThreadPoolExecutor
from types import TracebackType
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from dvnfc_cli.errors import InputError
from dvnfc_cli.records import Intrinsics
from dvnfc_cli.sim.world import World

ROUTES = ("context", "renderer")

RenderFuture = Future[tuple[NDArray[np.uint8], NDArray[np.float32]]]
"""A camera frame (rgb uint8 HxWx3, depth_m float32 HxW) being rendered."""


def _gl_context_class() -> Any:
    """The GL context class for MUJOCO_GL, whatever it was when mujoco was first imported."""
    backend = os.environ.get("MUJOCO_GL", "egl").strip().lower()
    if backend == "egl":
        from mujoco.egl import GLContext as EglContext

        return EglContext
    if backend == "osmesa":
        from mujoco.osmesa import GLContext as OsmesaContext

        return OsmesaContext
    return mujoco.GLContext


class Renderer:
    """Renders any UAV's camera of a World as (rgb uint8 HxWx3, depth_m float32 HxW)."""

    def __init__(
        self, world: World, width_px: int, height_px: int, *, route: str = "context", threaded: bool = False
    ) -> None:
        if route not in ROUTES:
            raise InputError(f"renderer route: {route!r} is not one of {', '.join(ROUTES)}")
        if width_px <= 0 or height_px <= 0:
            raise InputError(f"renderer: image size must be positive, got {width_px}x{height_px}")
        self.world = world
        self.width_px = int(width_px)
        self.height_px = int(height_px)
        self.route = route
        m = world.model
        m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), self.width_px)
        m.vis.global_.offheight = max(int(m.vis.global_.offheight), self.height_px)
        self.max_depth_m = float(world.scenario.camera.max_depth_m)
        self.intrinsics = Intrinsics.from_vfov(self.width_px, self.height_px, world.scenario.camera.vfov_deg)
        extent = float(m.stat.extent)
        self._znear = float(m.vis.map.znear) * extent
        self._zfar = float(m.vis.map.zfar) * extent
        self._gl: Any = None
        self._con: Any = None
        self._mj_renderer: mujoco.Renderer | None = None
        self._rgb = np.empty((self.height_px, self.width_px, 3), dtype=np.uint8)
        self._depth = np.empty((self.height_px, self.width_px), dtype=np.float32)
        self._pool: ThreadPoolExecutor | None = None
        if threaded:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="dvnfc-render")
            try:
                self._pool.submit(self._init_gl).result()
            except BaseException:
                self.close()
                raise
        else:
            self._init_gl()

    def _init_gl(self) -> None:
        """Create the GL context and MuJoCo's render context (on the thread that renders)."""
        m = self.world.model
        route = self.route
        try:
            if route == "context":
                self._gl = _gl_context_class()(self.width_px, self.height_px)
                self._gl.make_current()
                self._con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_50)
                mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
                # reversed z (0 = far): the float depth buffer keeps its precision far away
                self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
                self._scn = mujoco.MjvScene(m, maxgeom=m.ngeom + 16)
                self._opt = mujoco.MjvOption()
                self._cam = mujoco.MjvCamera()
                self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
                self._rect = mujoco.MjrRect(0, 0, self.width_px, self.height_px)
            else:
                if mujoco.GLContext is not _gl_context_class():
                    raise InputError(
                        "renderer route: mujoco was imported before MUJOCO_GL was set; "
                        "import dvnfc_cli.sim first or set MUJOCO_GL=egl"
                    )
                self._mj_renderer = mujoco.Renderer(m, self.height_px, self.width_px, max_geom=m.ngeom + 16)
        except InputError:
            self._free_gl()
            raise
        except Exception as err:
            self._free_gl()
            raise InputError(
                f"offscreen rendering (MUJOCO_GL={os.environ.get('MUJOCO_GL')}) failed: {err}"
            ) from err

    # -- rendering ---------------------------------------------------------------------------

    def render(self, uav_id: str) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """The UAV camera's image (HxWx3 RGB) and depth (HxW metres, 0 = invalid), new arrays."""
        return self.submit(uav_id).result()

    def submit(self, uav_id: str) -> RenderFuture:
        """Start rendering the UAV's camera of the world as it is now; the caller must not change
        the world's state until the future is done. Without a render thread it is done at once."""
        w = self.world
        h = w._handle(uav_id)
        w.sync()
        if self._pool is not None:
            return self._pool.submit(self._render, h.camera_id)
        done: RenderFuture = Future()
        try:
            done.set_result(self._render(h.camera_id))
        except BaseException as err:
            done.set_exception(err)
        return done

    def _render(self, camera_id: int) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        w = self.world
        if self.route == "context":
            if self._con is None:
                raise RuntimeError("Renderer.render called after close()")
            self._gl.make_current()
            self._cam.fixedcamid = camera_id
            mujoco.mjv_updateScene(
                w.model, w.data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scn
            )
            mujoco.mjr_render(self._rect, self._scn, self._con)
            mujoco.mjr_readPixels(self._rgb, self._depth, self._rect, self._con)
            rgb = np.ascontiguousarray(self._rgb[::-1])
            raw = self._depth[::-1]
            n, f = self._znear, self._zfar
            # reversed-z depth map: raw = 1 at znear, 0 at zfar
            depth = (n * f / ((f - n) * raw.astype(np.float64) + n)).astype(np.float32)
        else:
            r = self._mj_renderer
            if r is None:
                raise RuntimeError("Renderer.render called after close()")
            r.update_scene(w.data, camera=camera_id)
            rgb = r.render().copy()
            r.enable_depth_rendering()
            depth = r.render().copy()
            r.disable_depth_rendering()
        depth[(depth > self.max_depth_m) | ~np.isfinite(depth)] = 0.0
        return rgb, depth

    # -- resources ---------------------------------------------------------------------------

    def close(self) -> None:
        """Free the GL resources and stop the render thread (idempotent)."""
        pool, self._pool = self._pool, None
        if pool is not None:
            try:
                pool.submit(self._free_gl).result()
            finally:
                pool.shutdown(wait=True)
        else:
            self._free_gl()

    def _free_gl(self) -> None:
        if self._con is not None:
            self._con.free()
            self._con = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None
        if self._mj_renderer is not None:
            self._mj_renderer.close()
            self._mj_renderer = None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
