"""Rollout videos: the rollout's state capture, recording, headless EGL rendering, GIF/MP4 writing, file names."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image, ImageSequence

import envs
from advjax.evaluation import video
from advjax.config import SACConfig
from advjax.config import TrainConfig
from advjax.training.players import Lineup
from advjax.training.trainer import make_trainer
from tests.helpers import ROOT

TINY_SAC = SACConfig(hidden=(16, 16), critic_hidden=(16, 16), batch_size=16)
T = 5  # DClaw episode length in these tests
W, H = 96, 64  # small frames keep rendering fast


def tiny_config(task, **kw):
    return TrainConfig(task=task, num_envs=2, buffer_capacity=64, protagonist=TINY_SAC, adversary=TINY_SAC, **kw)


# ---- acting.rollout(capture=...) on the pure-JAX toy task (cheap to compile) ---------------------------------
def test_rollout_capture_stacks_reset_then_every_step_and_defaults_to_none():
    env = envs.make("PointReach")
    cfg = tiny_config("PointReach")
    tr = make_trainer(env, cfg)
    ts = tr.init(jax.random.key(0))
    capture = lambda s: {"obs": s.obs, "step": s.step_count}  # noqa: E731

    def both(ts, alpha, key):  # one compile for both: the plain call and the capturing one
        pro, noise = tr.agents.protagonist(ts.pro.actor_params, ts.obs_stats), tr.agents.disturbance("random")
        return tr.acting.rollout(pro, noise, alpha, key), tr.acting.rollout(pro, noise, alpha, key, capture=capture)

    plain, roll = jax.jit(both)(ts, jnp.float32(0.5), jax.random.key(1))
    assert plain.captured is None
    steps = env.episode_length
    assert roll.captured["obs"].shape == (steps + 1, cfg.num_envs, env.observation_size)
    np.testing.assert_array_equal(np.asarray(roll.captured["obs"][0]), np.asarray(roll.obs[0]))  # the reset
    np.testing.assert_array_equal(np.asarray(roll.captured["obs"][1:]), np.asarray(roll.next_obs))
    np.testing.assert_array_equal(np.asarray(roll.captured["step"][:, 0]), np.arange(steps + 1))
    # Capturing changes nothing else about the rollout.
    np.testing.assert_array_equal(np.asarray(roll.next_obs), np.asarray(plain.next_obs))
    np.testing.assert_array_equal(np.asarray(roll.reward), np.asarray(plain.reward))


# ---- DClawTurnFixed: record, render, write -----------------------------------------------------------------
@pytest.fixture(scope="module")
def dclaw():
    env = envs.make("DClawTurnFixed", episode_length=T)
    cfg = tiny_config("DClawTurnFixed")
    tr = make_trainer(env, cfg)
    ts = tr.init(jax.random.key(0))
    params = (ts.pro.actor_params, ts.adv.actor_params, ts.obs_stats)
    # No disturbance: the deterministic protagonist alone, so the episode can be replayed by hand below.
    traj = video.record(env, Lineup.of(cfg), *params, 0.0, "zero", episodes=2, seed=3)
    return env, cfg, tr, params, traj


@pytest.mark.slow
def test_record_shapes_and_capture_matches_stepping_by_hand(dclaw):
    env, cfg, tr, params, traj = dclaw
    assert set(traj) >= {"qpos", "return", "success_once"} and "mocap_pos" not in traj  # DClaw has no mocap
    assert traj["qpos"].shape == (2, T + 1, env.mj_model.nq)
    assert traj["return"].shape == (2,) and traj["success_once"].shape == (2,)

    @jax.jit
    def by_hand(pro_params, key):
        s0 = env.reset(key)

        def body(s, _):
            s = env.step(s, tr.pro.act(pro_params, s.obs[None], key, True)[0])
            return s, (s.data.qpos, s.reward)

        _, (qpos, reward) = jax.lax.scan(body, s0, None, length=T)
        return s0.data.qpos, qpos, reward

    q0, qs, rewards = jax.device_get(by_hand(params[0], jax.random.key(0)))
    for ep in range(2):  # the reset is deterministic: both episodes are this one
        np.testing.assert_array_equal(traj["qpos"][ep, 0], q0)
        np.testing.assert_allclose(traj["qpos"][ep, 1:], qs, atol=1e-5)
        np.testing.assert_allclose(traj["return"][ep], rewards.sum(), rtol=1e-4)
    assert np.abs(traj["qpos"][0, -1] - traj["qpos"][0, 0]).max() > 1e-3  # the claw moved


@pytest.mark.slow
def test_render_frames_follow_the_state(dclaw):
    env, _, _, _, traj = dclaw
    ep = video.episode(traj, 0)
    frames = video.render(env.mj_model, ep, width=W, height=H)
    assert frames.shape == (T + 1, H, W, 3) and frames.dtype == np.uint8
    assert frames.std() > 10  # not a blank image
    moved = np.abs(np.diff(ep["qpos"], axis=0)).max(axis=1) > 1e-4
    assert moved.any()
    for t in np.flatnonzero(moved):  # each step where the claw moved changes the picture
        assert np.abs(frames[t + 1].astype(int) - frames[t]).sum() > 0, t
    # A state renders the same every time; another state does not.
    again = video.render(env.mj_model, {"qpos": ep["qpos"][[0, -1]]}, width=W, height=H)
    np.testing.assert_array_equal(again[0], frames[0])
    np.testing.assert_array_equal(again[1], frames[-1])
    turned = ep["qpos"][:1].copy()
    turned[0, env.valve_qpos] += np.pi / 3  # the valve alone turned
    assert np.abs(video.render(env.mj_model, {"qpos": turned}, W, H)[0].astype(int) - frames[0]).sum() > 0
    # The model's own named camera is another view.
    side = video.render(env.mj_model, {"qpos": ep["qpos"][:1]}, W, H, camera="side")
    assert np.abs(side[0].astype(int) - frames[0]).mean() > 5
    with pytest.raises(ValueError, match="one episode"):
        video.render(env.mj_model, {"qpos": traj["qpos"]}, W, H)  # [episodes, T+1, nq]


@pytest.mark.slow
def test_gif_reopens_with_every_frame(dclaw, tmp_path):
    env, _, _, _, traj = dclaw
    frames = video.render(env.mj_model, video.episode(traj, 0), width=W, height=H)
    assert all(np.any(frames[t] != frames[t + 1]) for t in range(T))  # Pillow would merge equal frames
    path = video.write_video(frames, str(tmp_path / "sub" / "ep.gif"), fps=10)
    with Image.open(path) as im:
        assert im.n_frames == T + 1 and im.size == (W, H) and im.info["duration"] == 100
        back = np.stack([np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)])
    assert np.abs(back.astype(int) - frames).mean() < 4  # palette quantisation only
    with pytest.raises(ValueError, match="uint8"):
        video.write_video(frames.astype(np.float32), str(tmp_path / "bad.gif"))
    with pytest.raises(ValueError, match="use .gif or .mp4"):
        video.write_video(frames, str(tmp_path / "ep.avi"))


@pytest.mark.slow
def test_mp4_without_ffmpeg_is_a_clear_error(dclaw, tmp_path, monkeypatch):
    env, cfg, _, params, _ = dclaw
    monkeypatch.setattr(video.shutil, "which", lambda name: None)
    frames = np.zeros((2, H, W, 3), np.uint8)
    with pytest.raises(RuntimeError, match=r"ffmpeg.*\.gif.*install ffmpeg"):
        video.write_video(frames, str(tmp_path / "ep.mp4"))
    with pytest.raises(RuntimeError, match="ffmpeg"):  # before any rollout
        video.write_condition_videos(str(tmp_path), env, Lineup.of(cfg), *params, [("zero", 0.0)], fmt="mp4")
    assert not list(tmp_path.iterdir())


def test_mp4_pipes_raw_rgb_frames_to_ffmpeg(tmp_path, monkeypatch):
    """A stand-in `ffmpeg` on PATH records its arguments and stdin (no real ffmpeg here)."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "ffmpeg"
    fake.write_text('#!/bin/sh\n'
                    'for last; do :; done\n'
                    'if [ -n "$FAKE_FFMPEG_FAIL" ]; then echo "Unknown encoder libx264" >&2; exit 1; fi\n'
                    'echo "$@" > "$last.args"; cat > "$last"\n')
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    frames = np.random.default_rng(0).integers(0, 255, (3, 7, 5, 3), dtype=np.uint8)  # odd sizes: padded
    path = video.write_video(frames, str(tmp_path / "ep.mp4"), fps=25)
    assert open(path, "rb").read() == frames.tobytes()
    args = open(path + ".args").read().split()
    for flag, value in (("-s", "5x7"), ("-r", "25"), ("-pix_fmt", "rgb24"), ("-f", "rawvideo"), ("-i", "-")):
        assert value in args and args[args.index(value) - 1] == flag, (flag, args)
    monkeypatch.setenv("FAKE_FFMPEG_FAIL", "1")
    with pytest.raises(RuntimeError, match="ffmpeg failed.*Unknown encoder"):
        video.write_video(frames, str(tmp_path / "bad.mp4"))


@pytest.mark.skipif(video.shutil.which("ffmpeg") is None, reason="no ffmpeg binary on PATH")
def test_mp4_with_ffmpeg(tmp_path):
    frames = np.random.default_rng(0).integers(0, 255, (4, H, W, 3), dtype=np.uint8)
    path = video.write_video(frames, str(tmp_path / "ep.mp4"), fps=10)
    assert os.path.getsize(path) > 0


@pytest.mark.slow
def test_condition_videos_names_and_contents(dclaw, tmp_path):
    env, cfg, _, params, traj = dclaw
    paths = video.write_condition_videos(str(tmp_path), env, Lineup.of(cfg), *params, [("zero", 0.0), ("zero", 0.8)],
                                         episodes=2, label="sac", seed=3, width=W, height=H)
    names = [os.path.basename(p) for p in paths]
    assert names == ["sac_zero_a0_ep0.gif", "sac_zero_a0_ep1.gif", "sac_zero_a0.8_ep0.gif", "sac_zero_a0.8_ep1.gif"]
    with Image.open(paths[0]) as im:
        assert im.n_frames == T + 1 and im.size == (W, H)
        first = np.asarray(im.convert("RGB"))
    plain = video.render(env.mj_model, video.episode(traj, 0), W, H)[0]
    assert np.abs(first[20:].astype(int) - plain[20:]).mean() < 4  # the same episode below the caption
    assert np.abs(first[:12].astype(int) - plain[:12]).mean() > 20  # the caption band


# ---- DoubleArmPick: mocap and goal capture, goal marker ------------------------------------------------------
@pytest.mark.slow
def test_double_arm_capture_has_mocap_and_goal_and_draws_the_goal():
    env = envs.make("DoubleArmPick", episode_length=3)
    capture = video.capture_fn(env)
    got = jax.device_get(jax.jit(lambda k: capture(env.reset(k)))(jax.random.key(0)))
    assert set(got) == {"qpos", "mocap_pos", "mocap_quat", "goal"}
    assert got["mocap_pos"].shape == (2, 3) and got["mocap_quat"].shape == (2, 4)
    np.testing.assert_allclose(got["mocap_pos"], env.start_grip, atol=1e-6)
    one = {k: v[None] for k, v in got.items()}
    with_goal = video.render(env.mj_model, one)[0]  # the default 320 x 240: the sphere is a few pixels wide
    assert with_goal.shape == (240, 320, 3)
    without = video.render(env.mj_model, {k: v for k, v in one.items() if k != "goal"})[0]
    greener = (with_goal[..., 1].astype(int) - without[..., 1]) > 20
    assert greener.sum() > 20  # the goal sphere
    # Mocap bodies are written too: moving the protagonist's mocap target (and its gripper) changes the frame.
    moved = {k: v.copy() for k, v in one.items()}
    root = env.mj_model.jnt_qposadr[env.mj_model.joint("pro_root").id]
    moved["qpos"][0, root : root + 3] += (0.0, 0.0, 0.1)
    moved["mocap_pos"][0, 0] += (0.0, 0.0, 0.1)
    assert np.abs(video.render(env.mj_model, moved)[0].astype(int) - with_goal).sum() > 0
    with pytest.raises(ValueError, match="no MuJoCo model"):
        video.capture_fn(envs.make("PointReach"))


def test_egl_is_used_even_when_mujoco_was_imported_first():
    """mujoco picks its GL backend at import; with MUJOCO_GL unset and mujoco imported before advjax.evaluation.video
    it would pick GLFW, which has no display here."""
    code = ("import mujoco, numpy as np\n"
            "import envs\n"
            "from advjax.evaluation import video\n"
            "m = envs.make('DClawTurnFixed').mj_model\n"
            "f = video.render(m, {'qpos': m.qpos0[None]}, 32, 24)\n"
            "assert f.shape == (1, 24, 32, 3) and f.std() > 0\n"
            "from mujoco.rendering.classic import gl_context\n"
            "print('ok', gl_context.GLContext.__module__)\n")
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "ok mujoco.egl" in out.stdout


def test_render_caption_and_gif_of_hand_made_dclaw_states(tmp_path):
    """Rendering in-process from states written by hand (no MJX rollout): a state renders the same every
    time and a turned valve does not, the caption blackens the top band, and the GIF keeps every frame."""
    from envs.dclaw import RESET_POSE

    env = envs.make("DClawTurnFixed")
    qpos = np.tile(env.mj_model.qpos0, (3, 1))
    qpos[:, env.claw_qpos] = RESET_POSE
    qpos[1, env.valve_qpos] += np.pi / 3  # the valve alone turned
    qpos[2, env.claw_qpos[0]] += 0.4  # a finger joint moved
    frames = video.render(env.mj_model, {"qpos": qpos}, W, H)
    assert frames.shape == (3, H, W, 3) and frames.dtype == np.uint8 and frames.std() > 10
    np.testing.assert_array_equal(video.render(env.mj_model, {"qpos": qpos[:1]}, W, H)[0], frames[0])
    assert all(np.abs(frames[i].astype(int) - frames[0]).sum() > 0 for i in (1, 2))
    captioned = video.caption(frames, "zero")
    assert captioned[:, :12].mean() < frames[:, :12].mean() and np.array_equal(captioned[:, 20:], frames[:, 20:])
    path = video.write_video(captioned, str(tmp_path / "states.gif"), fps=5)
    with Image.open(path) as im:
        assert im.n_frames == 3 and im.size == (W, H) and im.info["duration"] == 200
