"""Rollout videos for evaluation: run a policy in MJX, then replay its states headless in MuJoCo's renderer.

    paths = write_condition_videos("videos", env, lineup, pro_params, adv_params, obs_stats,
                                   conditions=[("zero", 0.0), ("adversary", 0.8)], episodes=2, label="advsac")

`record` runs `episodes` episodes with the training code's own rollout (deterministic protagonist, as in
`advjax.evaluation.evaluators`, the same fixed key for every condition) and collects each state's qpos (and, for models
with mocap bodies, mocap_pos / mocap_quat; for goal tasks the goal) after the reset and after every step.
`render` writes those into a plain `mujoco.MjData`, runs `mj_forward` and renders each state; `write_video`
writes a GIF with Pillow, or an MP4 through an `ffmpeg` binary on PATH (piped raw RGB frames).

Rendering needs an OpenGL backend, chosen by the environment variable MUJOCO_GL before mujoco creates its
first GL context: "egl" (headless; the default this module sets when MUJOCO_GL is unset), "osmesa" (headless,
software; needs libOSMesa, not installed here) or "glfw" (needs a display). EGL here is Mesa's through
libglvnd; on Debian 12 (`dpkg -S`, and the libraries a render actually loads):
  * libegl1: /lib/x86_64-linux-gnu/libEGL.so.1, the libglvnd EGL loader (depends on libglvnd0 and libegl-mesa0);
  * libegl-mesa0: /lib/x86_64-linux-gnu/libEGL_mesa.so.0, Mesa's EGL vendor library the loader picks;
  * libgl1-mesa-dri: the DRI drivers, among them swrast_dri.so, the software rasteriser used without a GPU;
  * libopengl0: libOpenGL.so.0, the GL entry points PyOpenGL's EGL platform loads.
So `apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0` gives a machine MUJOCO_GL=egl rendering.
Call `mujoco.Renderer.close()` before exit (`render` does): its __del__ at interpreter shutdown otherwise
prints a harmless TypeError.
"""

from __future__ import annotations

import os

_GL_CHOSEN = "MUJOCO_GL" in os.environ  # the user's choice, kept as is
os.environ.setdefault("MUJOCO_GL", "egl")  # mujoco reads it when first imported

import functools  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402

import jax  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from advjax.training import players  # noqa: E402
from advjax.training.acting import episode_summary, make_acting  # noqa: E402
from advjax.training.players import Lineup, is_goal_task  # noqa: E402



def _use_egl_unless_chosen():
    """mujoco picks its GL backend when it is first imported. If that happened before this module set
    MUJOCO_GL (e.g. `import envs` first) with MUJOCO_GL unset, it picked GLFW, which needs a display; switch
    that choice to EGL. An explicit MUJOCO_GL is never overridden."""
    if _GL_CHOSEN:
        return
    try:
        from mujoco.rendering.classic import gl_context
    except ImportError:
        return
    current = getattr(gl_context, "GLContext", None)
    if current is not None and getattr(current, "__module__", "").startswith("mujoco.egl"):
        return
    try:
        from mujoco.egl import GLContext
    except ImportError:  # EGL or PyOpenGL missing: leave mujoco's choice (its error names the problem)
        return
    gl_context.GLContext = GLContext  # what mujoco.Renderer instantiates
    mujoco.GLContext = GLContext


_use_egl_unless_chosen()

# Free-camera views per MuJoCo model name (the <mujoco model=...> of envs/assets/*.xml).
CAMERAS = {
    # From the front and above, looking down between the fingers: claw, valve arms, the valve's blue mark
    # and the green target mark stay visible through a half turn.
    "dclaw_turn_fixed": dict(lookat=(0.0, 0.0, 0.13), distance=0.6, elevation=-50.0, azimuth=90.0),
    # From the -y side of the table, so both grippers (pro on the left, adv on the right), the block and
    # goals up to 0.45 m above the table are in view.
    "double_arm_pick": dict(lookat=(1.3, 0.75, 0.55), distance=1.3, elevation=-30.0, azimuth=90.0),
}
GOAL_RGBA = (0.1, 0.9, 0.1, 0.45)  # the goal marker of goal-conditioned tasks (a translucent green sphere)
GOAL_RADIUS = 0.02  # m
CAPTURED_KEYS = ("qpos", "mocap_pos", "mocap_quat", "goal")


def model_name(mj_model: mujoco.MjModel) -> str:
    return bytes(mj_model.names).split(b"\0", 1)[0].decode()


def default_camera(mj_model: mujoco.MjModel) -> mujoco.MjvCamera:
    """The task's free camera from CAMERAS, else one framing the whole model (MuJoCo's model statistics)."""
    view = CAMERAS.get(model_name(mj_model))
    if view is None:
        view = dict(lookat=tuple(mj_model.stat.center), distance=2.0 * float(mj_model.stat.extent),
                    elevation=-30.0, azimuth=90.0)
    return free_camera(**view)


def free_camera(lookat, distance: float, elevation: float, azimuth: float) -> mujoco.MjvCamera:
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = lookat
    cam.distance, cam.elevation, cam.azimuth = distance, elevation, azimuth
    return cam


def _camera(mj_model, camera):
    """None: the default view; a str/int: the model's named/numbered camera; a dict: a free camera; else as is."""
    if camera is None:
        return default_camera(mj_model)
    if isinstance(camera, dict):
        return free_camera(**camera)
    return camera


def capture_fn(env):
    """The function of one env State that `rollout(capture=...)` stacks: a dict with qpos, mocap_pos and
    mocap_quat when the model has mocap bodies, and the goal for goal-conditioned tasks."""
    m = getattr(env, "mj_model", None)
    if m is None:
        raise ValueError(f"{getattr(env, 'name', env)} has no MuJoCo model (env.mj_model) to render")
    mocap, goal = m.nmocap > 0, is_goal_task(env)

    def capture(s):
        out = {"qpos": s.data.qpos}
        if mocap:
            out.update(mocap_pos=s.data.mocap_pos, mocap_quat=s.data.mocap_quat)
        if goal:
            out["goal"] = s.desired_goal
        return out

    return capture


@functools.lru_cache(maxsize=8)
def make_recorder(env, lineup: Lineup, episodes: int, adversary_deterministic: bool = False):
    """A jitted (pro_params, adv_params, obs_stats, alpha, key, source) -> (captured [T+1, B, ...], summary [B]);
    `source` is static, alpha traced. Cached per (env, lineup, episodes, adversary_deterministic)."""
    rollout = make_acting(env, lineup.mode, episodes).rollout
    agents = players.make_agents(env, lineup)
    capture = capture_fn(env)

    def run(pro_params, adv_params, obs_stats, alpha, key, source):
        pro = agents.protagonist(pro_params, obs_stats, deterministic=True)
        adv = agents.disturbance(source, adv_params, obs_stats, adversary_deterministic)
        r = rollout(pro, adv, alpha, key, capture=capture)
        return r.captured, episode_summary(r)

    return jax.jit(run, static_argnames="source")


def record(env, lineup: Lineup, pro_params, adv_params, obs_stats, alpha, source, episodes, seed=0,
           adversary_deterministic=False) -> dict:
    """`episodes` evaluation episodes of one condition (disturbance `source` at amplitude `alpha`).

    Returns NumPy arrays: the captured states [episodes, T+1, ...] (qpos, and mocap_pos / mocap_quat / goal
    where the task has them; index 0 is the reset state) and the per-episode results of
    `advjax.training.acting.episode_summary` [episodes] (return, success_once and success_final where reported).
    """
    key = (env, lineup, int(episodes), bool(adversary_deterministic))
    try:
        hash(key)
    except TypeError:  # an unhashable env: build (and compile) without the cache
        recorder = make_recorder.__wrapped__(*key)
    else:
        recorder = make_recorder(*key)
    captured, summary = jax.device_get(recorder(pro_params, adv_params, obs_stats, np.float32(alpha),
                                                jax.random.key(seed), source))
    out = {k: np.swapaxes(np.asarray(v), 0, 1) for k, v in captured.items()}
    out.update({k: np.asarray(v) for k, v in summary.items()})
    return out


def episode(trajectory: dict, i: int) -> dict:
    """Episode `i` of `record`'s output: the captured arrays [T+1, ...]."""
    return {k: v[i] for k, v in trajectory.items() if k in CAPTURED_KEYS}


def _add_sphere(scene, pos, radius, rgba):
    if scene.ngeom >= scene.maxgeom:
        return
    mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                        np.array([radius, 0.0, 0.0]), np.asarray(pos, np.float64), np.eye(3).reshape(-1),
                        np.asarray(rgba, np.float32))
    scene.ngeom += 1


def render(mj_model, trajectory: dict, width: int = 320, height: int = 240, camera=None) -> np.ndarray:
    """Renders one episode's captured states: uint8 frames [T+1, height, width, 3].

    `trajectory` holds qpos [T+1, nq] and optionally mocap_pos / mocap_quat [T+1, nmocap, ...] and goal
    [T+1, 3] (drawn as a green sphere); other keys are ignored. `camera`: None (the task's default view,
    CAMERAS), a camera name or id of the model, a dict of free-camera fields (lookat, distance, elevation,
    azimuth) or a mujoco.MjvCamera.
    """
    qpos = np.asarray(trajectory["qpos"])
    if qpos.ndim != 2 or qpos.shape[1] != mj_model.nq:
        raise ValueError(f"qpos must be [T+1, nq={mj_model.nq}] (one episode), got shape {qpos.shape}")
    mocap_pos, mocap_quat = trajectory.get("mocap_pos"), trajectory.get("mocap_quat")
    goal = trajectory.get("goal")
    cam = _camera(mj_model, camera)
    d = mujoco.MjData(mj_model)
    frames = np.empty((len(qpos), height, width, 3), np.uint8)
    r = mujoco.Renderer(mj_model, height, width)
    try:
        for t in range(len(qpos)):
            d.qpos[:] = qpos[t]
            if mocap_pos is not None:
                d.mocap_pos[:] = mocap_pos[t]
            if mocap_quat is not None:
                d.mocap_quat[:] = mocap_quat[t]
            mujoco.mj_forward(mj_model, d)
            r.update_scene(d, camera=cam)
            if goal is not None:
                _add_sphere(r.scene, goal[t], GOAL_RADIUS, GOAL_RGBA)
            frames[t] = r.render()
    finally:
        r.close()
    return frames


def caption(frames: np.ndarray, text: str) -> np.ndarray:
    """The frames with `text` on a black band along the top (Pillow's default font)."""
    from PIL import Image, ImageDraw

    out = np.empty_like(frames)
    for t, f in enumerate(frames):
        im = Image.fromarray(f)
        draw = ImageDraw.Draw(im)
        draw.rectangle((0, 0, im.width, 13), fill=(0, 0, 0))
        draw.text((3, 1), f"{text}  t={t}", fill=(255, 255, 255))
        out[t] = np.asarray(im)
    return out


def _check_format(path: str) -> str:
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".gif", ".mp4"):
        raise ValueError(f"unsupported video format {ext or path!r}: use .gif or .mp4")
    if ext == ".mp4" and shutil.which("ffmpeg") is None:
        raise RuntimeError(f"cannot write {path}: .mp4 needs an ffmpeg binary on PATH and none was found; "
                           "write a .gif instead or install ffmpeg")
    return ext


def write_video(frames, path: str, fps: float = 10) -> str:
    """Writes uint8 frames [N, H, W, 3] to `path` (.gif via Pillow, .mp4 via ffmpeg) and returns the path.

    GIF frame durations are whole milliseconds (players round to 10 ms); Pillow merges identical consecutive
    frames into one (durations add up).
    """
    ext = _check_format(path)
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or len(frames) == 0:
        raise ValueError(f"frames must be uint8 [N>0, H, W, 3], got {frames.dtype} {frames.shape}")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    if ext == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(round(1000 / fps)), loop=0)
        return path
    n, h, w, _ = frames.shape
    cmd = [shutil.which("ffmpeg"), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
           "-s", f"{w}x{h}", "-r", f"{fps:g}", "-i", "-", "-an", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2",
           "-vcodec", "libx264", "-pix_fmt", "yuv420p", path]
    proc = subprocess.run(cmd, input=frames.tobytes(), stderr=subprocess.PIPE, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"ffmpeg failed writing {path}: {proc.stderr.decode(errors='replace').strip()}")
    return path


def default_fps(env) -> float:
    """Real time: one frame per env step."""
    profile = getattr(env, "profile", None)
    return round(1.0 / profile.control_dt) if profile is not None else 10


def write_condition_videos(out_dir: str, env, lineup: Lineup, pro_params, adv_params, obs_stats, conditions, episodes=2,
                           label="policy", seed=0, fmt="gif", fps=None, width=320, height=240, camera=None,
                           adversary_deterministic=False, captions=True) -> list:
    """One video per condition (source, alpha) and episode: `<out_dir>/<label>_<source>_a<alpha>_ep<i>.<fmt>`.

    Every condition runs the same `episodes` episodes (the same key, `seed`), one compile per source.
    `captions` writes label, condition, episode, its return and success_once, and the step on each frame.
    Returns the written paths in order.
    """
    fmt = fmt.lstrip(".").lower()
    _check_format(f"video.{fmt}")  # fail before any rollout
    fps = default_fps(env) if fps is None else fps
    paths = []
    for source, alpha in conditions:
        traj = record(env, lineup, pro_params, adv_params, obs_stats, alpha, source, episodes, seed,
                      adversary_deterministic)
        for i in range(episodes):
            frames = render(env.mj_model, episode(traj, i), width, height, camera)
            if captions:
                text = f"{label} {source} a={alpha:g} ep{i} R={traj['return'][i]:.1f}"
                if "success_once" in traj:
                    text += f" succ={traj['success_once'][i]:.0f}"
                frames = caption(frames, text)
            path = os.path.join(out_dir, f"{label}_{source}_a{alpha:g}_ep{i}.{fmt}")
            paths.append(write_video(frames, path, fps))
    return paths
