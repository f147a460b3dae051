"""``vitlctl bench render``: frames per second of each renderer at 640x480 along the outback leg.

Rows: ``mesh``; ``gaussian`` on the CPU at each requested count of Gaussians
(the procedural ship exported at that count); ``gaussian`` with gsplat on CUDA
where CUDA and gsplat are present, else the same rows with ``fps: null`` and
the reason.  Every frame is a full ``render()`` (image and keypoints), with
the nominal look; warm-up frames (numba compilation) are not timed.
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable

import numpy as np

from vitlctl.scene.camera import body_pose


def outback_leg_poses(n: int = 16, altitude_m: float = 1.0, leg_length_m: float = 7.5):
    """Body poses along the outback leg: x from 0 to -leg_length at ``altitude_m``, facing the bow."""
    return [body_pose([-leg_length_m * k / max(1, n - 1), 0.0, altitude_m], 0.0) for k in range(n)]


def _time_frames(renderer, poses, frames: int, warmup: int, tick: Callable[[], None] | None) -> dict:
    for k in range(warmup):
        renderer.render_body(poses[k % len(poses)])
    times = []
    for k in range(frames):
        t0 = time.perf_counter()
        renderer.render_body(poses[k % len(poses)])
        times.append(time.perf_counter() - t0)
        if tick:
            tick()
    total = float(np.sum(times))
    return {"fps": frames / total, "ms_per_frame_median": 1e3 * float(np.median(times)),
            "ms_per_frame_max": 1e3 * float(np.max(times)), "frames": frames}


def bench_render(
    gaussians: tuple[int, ...] = (100_000, 1_000_000),
    mesh_frames: int = 300,
    gaussian_frames: int = 20,
    warmup: int = 3,
    progress: Callable[[str, int], Callable[[], None]] | None = None,
) -> dict:
    """Measure every renderer; returns ``{"rows": [{"renderer", "backend", "gaussians", "fps", ...}], ...}``.

    ``progress(description, total)`` is called once per row and returns a
    function to call after each timed frame (the CLI hooks rich in here).
    """
    import numba

    from vitlctl.config.renderer import GaussianRendererConfig, MeshRendererConfig
    from vitlctl.render.export import ship_gaussians
    from vitlctl.render.gaussian import GaussianRenderer, gsplat_status
    from vitlctl.render.mesh import MeshRenderer
    from vitlctl.scene import randomize

    poses = outback_leg_poses()
    rows = []

    def task(desc: str, total: int):
        return progress(desc, total) if progress else None

    mesh = MeshRenderer(MeshRendererConfig())
    rows.append({"renderer": "mesh", "backend": "cpu (numba z-buffer)", "gaussians": None,
                 **_time_frames(mesh, poses, mesh_frames, warmup, task("mesh", mesh_frames))})
    look = randomize.nominal(GaussianRendererConfig().appearance)
    ok, why = gsplat_status()
    for n in gaussians:
        model = ship_gaussians(int(n), look)
        r = GaussianRenderer(GaussianRendererConfig(backend="cpu"), model=model)
        rows.append({"renderer": "gaussian", "backend": "cpu (numba tiles)", "gaussians": int(n),
                     **_time_frames(r, poses, gaussian_frames, warmup, task(f"gaussian cpu {n:,}", gaussian_frames))})
        if ok:
            g = GaussianRenderer(GaussianRendererConfig(backend="gsplat"), model=model)
            rows.append({"renderer": "gaussian", "backend": "gsplat (CUDA)", "gaussians": int(n),
                         **_time_frames(g, poses, 5 * gaussian_frames, warmup,
                                        task(f"gaussian gsplat {n:,}", 5 * gaussian_frames))})
        else:
            rows.append({"renderer": "gaussian", "backend": "gsplat (CUDA)", "gaussians": int(n), "fps": None,
                         "note": f"not measured: {why}"})
        del model
    return {
        "rows": rows,
        "resolution": [mesh.camera.width, mesh.camera.height],
        "poses": "outback leg, x = 0 .. -7.5 m at 1.0 m, facing the bow (16 poses, cycled)",
        "machine": {"cpus": os.cpu_count(), "numba_threads": numba.get_num_threads(), "platform": platform.platform(),
                    "processor": platform.processor() or platform.machine()},
    }
