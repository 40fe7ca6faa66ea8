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


def push_at(world: WorldConfig, t: float) -> np.ndarray | None:
    """The push force (N, world frame) acting at time ``t``, or None."""
    for p in world.pushes:
        if p.time <= t < p.time + p.duration:
            return np.asarray(p.force, dtype=float)
    return None


def draw_push(scene: mujoco.MjvScene, trunk_pos: np.ndarray, force: np.ndarray) -> None:
    """A red arrow into the trunk along the push, 1 cm per 2 N, drawn into ``scene``."""
    n = float(np.linalg.norm(force))
    if n <= 0 or scene.ngeom >= scene.maxgeom:
        return
    tip = np.asarray(trunk_pos, dtype=float)
    tail = tip - force / n * (0.12 + n / 200.0)
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                        np.array([0.9, 0.1, 0.1, 1.0], dtype=np.float32))
    mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_ARROW, 0.015, tail, tip)
    scene.ngeom += 1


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
    trunk = model.body("trunk").id
    step = max(1, int(round(1.0 / (fps * (t[1] - t[0]))))) if len(t) > 1 else 1
    with imageio.get_writer(path, fps=fps, codec="libx264", quality=6, macro_block_size=16) as w:
        for i in range(0, len(t), step):
            data.qpos[:] = qpos[i]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam)
            f = push_at(world, float(t[i]))
            if f is not None:
                draw_push(renderer.scene, data.xpos[trunk], f)
            w.append_data(renderer.render())
    renderer.close()
    return path


def render_side_by_side(world: WorldConfig, runs: dict[str, tuple[np.ndarray, np.ndarray]], path: str,
                        fps: int = 20, size: tuple[int, int] = (360, 416), t_end: float | None = None,
                        fast: bool = False, still_at: float | None = None) -> str:
    """One MP4 with the named runs side by side, left to right; ``runs[name] = (qpos (T, 19), t (T,))``.
    A run that ended early (a fall) holds its last frame. Each panel is labelled with its name; a push is
    drawn as a red arrow into the trunk, the payload as an orange box once it is attached. The robot is
    drawn with the Go1's visual meshes, without shadows or reflections (they triple the CPU's software
    renderer's time); ``fast`` draws the collision primitives instead. ``still_at``: also save the frame
    nearest that time as ``still.png`` beside the video."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import imageio
    from PIL import Image, ImageDraw

    model = build_model(world)
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, height=size[0], width=size[1])
    cam = tracking_camera(model, 1.8)
    trunk = model.body("trunk").id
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
                f = push_at(world, float(t[i]))
                if f is not None:
                    draw_push(renderer.scene, data.xpos[trunk], f)
                renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False  # 3x the software renderer's time
                renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
                img = Image.fromarray(renderer.render())
                ImageDraw.Draw(img).text((8, 8), f"{name}  t = {tf:4.1f} s", fill=(255, 255, 255))
                panels.append(np.asarray(img))
            frame = np.concatenate(panels, axis=1)
            w.append_data(frame)
            if still_at is not None and abs(tf - still_at) < 0.5 / fps:
                Image.fromarray(frame).save(os.path.join(os.path.dirname(os.path.abspath(path)), "still.png"))
    renderer.close()
    return path
