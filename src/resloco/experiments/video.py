"""MP4 from a recorded trace, rendered off-screen (set MUJOCO_GL=egl on a headless machine)."""

from __future__ import annotations

import os

import mujoco
import numpy as np

from resloco.sim.world import WorldConfig, build_model


def render_video(world: WorldConfig, qpos: np.ndarray, t: np.ndarray, path: str, fps: int = 25,
                 size: tuple[int, int] = (480, 640), payload_on: np.ndarray | None = None) -> str:
    """Render the robot following ``qpos`` (T, 19) sampled at times ``t``. Returns the path."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import imageio

    model = build_model(world)
    if world.payload_mass > 0:
        model.body_mass[model.body("payload").id] = world.payload_mass
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, height=size[0], width=size[1])
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = model.body("trunk").id
    cam.distance, cam.elevation, cam.azimuth = 1.6, -20.0, 120.0
    step = max(1, int(round(1.0 / (fps * (t[1] - t[0]))))) if len(t) > 1 else 1
    with imageio.get_writer(path, fps=fps, codec="libx264", quality=6, macro_block_size=16) as w:
        for i in range(0, len(t), step):
            data.qpos[:] = qpos[i]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam)
            w.append_data(renderer.render())
    renderer.close()
    return path
