"""MP4 from a recorded trace, rendered off-screen (set MUJOCO_GL=egl on a headless machine)."""

from __future__ import annotations

import os

import mujoco
import numpy as np

from resloco.sim.world import WorldConfig, build_model


def tracking_camera(model: mujoco.MjModel, distance: float) -> mujoco.MjvCamera:
    """A camera that follows the trunk from the front-left, slightly above."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = model.body("trunk").id
    cam.distance, cam.elevation, cam.azimuth = distance, -20.0, 120.0
    return cam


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
    cam = tracking_camera(model, 1.6)
    step = max(1, int(round(1.0 / (fps * (t[1] - t[0]))))) if len(t) > 1 else 1
    with imageio.get_writer(path, fps=fps, codec="libx264", quality=6, macro_block_size=16) as w:
        for i in range(0, len(t), step):
            data.qpos[:] = qpos[i]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam)
            w.append_data(renderer.render())
    renderer.close()
    return path


def render_side_by_side(world: WorldConfig, runs: dict[str, tuple[np.ndarray, np.ndarray]], path: str,
                        fps: int = 20, size: tuple[int, int] = (360, 416), t_end: float | None = None,
                        fast: bool = True) -> str:
    """One MP4 with the named runs side by side, left to right; ``runs[name] = (qpos (T, 19), t (T,))``.
    A run that ended early (a fall) holds its last frame. Each panel is labelled with its name.
    ``fast`` draws the collision primitives instead of the 200k-triangle visual meshes and skips shadows
    and reflections: about 8x faster with the CPU's software renderer."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import imageio
    from PIL import Image, ImageDraw

    model = build_model(world)
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, height=size[0], width=size[1])
    cam = tracking_camera(model, 1.8)
    opt = mujoco.MjvOption()
    if fast:
        opt.geomgroup[:] = 0
        opt.geomgroup[[0, 1, 3]] = 1
    t_end = max(float(t[-1]) for _, t in runs.values()) if t_end is None else t_end
    payload_geom = int(model.body_geomadr[model.body("payload").id])
    times = np.arange(0.0, t_end, 1.0 / fps)
    with imageio.get_writer(path, fps=fps, codec="libx264", quality=6, macro_block_size=8) as w:
        for tf in times:
            if world.payload_mass > 0:  # the payload box appears when it is attached
                model.geom_rgba[payload_geom, 3] = 1.0 if tf >= world.payload_at else 0.0
            panels = []
            for name, (qpos, t) in runs.items():
                i = min(int(np.searchsorted(t, tf)), len(t) - 1)
                data.qpos[:] = qpos[i]
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera=cam, scene_option=opt)
                if fast:
                    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
                    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
                img = Image.fromarray(renderer.render())
                ImageDraw.Draw(img).text((8, 8), f"{name}  t = {tf:4.1f} s", fill=(255, 255, 255))
                panels.append(np.asarray(img))
            w.append_data(np.concatenate(panels, axis=1))
    renderer.close()
    return path
