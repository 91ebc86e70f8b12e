"""Offscreen camera rendering: one lazily made ``mujoco.Renderer`` per image size, reused, closed explicitly.

Set ``MUJOCO_GL`` (``egl`` headless) before the first ``import mujoco`` in the process; the package's
``__init__`` does it. Shadows are off and MSAA is 0 in the scene XML, which makes CPU rendering ~50× cheaper.
"""

from __future__ import annotations

import mujoco
import numpy as np


class CameraRenderer:
    """Renders named cameras of ``model`` to (H, W, 3) uint8 arrays.

    Args:
        model: compiled scene; its offscreen buffer (``vis.global_.offwidth/offheight``) must be at least
            as large as every requested image.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}

    def _get(self, height: int, width: int) -> mujoco.Renderer:
        key = (height, width)
        r = self._renderers.get(key)
        if r is None:
            vis = self.model.vis.global_
            if width > vis.offwidth or height > vis.offheight:
                raise ValueError(
                    f"image {height}x{width} exceeds the offscreen buffer {vis.offheight}x{vis.offwidth}; "
                    f"raise SimConfig.offscreen_size"
                )
            r = mujoco.Renderer(self.model, height=height, width=width)
            self._renderers[key] = r
        return r

    def render(
        self, data: mujoco.MjData, cameras: tuple[str, ...], height: int, width: int
    ) -> dict[str, np.ndarray]:
        """{camera name: (height, width, 3) uint8} for the current state of ``data``."""
        r = self._get(height, width)
        out = {}
        for cam in cameras:
            r.update_scene(data, camera=cam)
            out[cam] = r.render()
        return out

    def close(self) -> None:
        """Free every GL context (call explicitly; teardown at interpreter exit can raise ctypes errors)."""
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()
