"""Flight animations: the eye-map raster against exact values, the chase camera against its own
renderer, the video writers (MP4, the GIF fallback, TensorBoard), and the eval program writing one
animation per controller of the convergent example."""

import io
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from hebbvision import load_config
from hebbvision.animation import (
    ChaseCamera,
    EyeMapRaster,
    FlightRecorder,
    GifFrames,
    add_gif_summary,
    frame_schedule,
    open_video,
)
from hebbvision.animation import video as video_module
from hebbvision.config import AnimationConfig, ConfigError
from hebbvision.eye.registry import get_eye
from hebbvision.programs.evaluate import evaluate
from hebbvision.runs.plotting import azimuth_elevation
from hebbvision.scenes import world_from_config

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke.yaml"


def smoke(*overrides):
    return load_config(SMOKE, list(overrides))


@pytest.fixture(scope="module")
def world():
    return world_from_config(smoke().world)


pytestmark = pytest.mark.usefixtures("one_thread")  # small batches: see conftest


# ---- the eye map -------------------------------------------------------------------------------------
def _pixel_angles(raster):
    cols, rows = np.meshgrid(np.arange(raster.width), np.arange(raster.height))
    return 180 - (cols + 0.5) * 360 / raster.width, 90 - (rows + 0.5) * 180 / raster.height


@pytest.mark.parametrize("name", ["buchner71", "icosphere"])
def test_eye_map_interpolates_linear_values_exactly(name):
    """Values linear in (azimuth, elevation) are reproduced exactly inside every drawn triangle (linear
    interpolation, as matplotlib's Gouraud shading of plotting.eye_figure), away from the seam copies."""
    eye = get_eye(name) if name == "buchner71" else get_eye(name, subdivisions=3)
    raster = EyeMapRaster(eye, height=60)
    az, el = (np.degrees(a) for a in azimuth_elevation(eye.directions))
    az_p, el_p = _pixel_angles(raster)
    elevation = raster(el)
    drawn = np.isfinite(elevation)
    np.testing.assert_allclose(elevation[drawn], el_p[drawn], atol=1e-3)
    away = drawn & (np.abs(az_p) < 150)  # triangles of the original axes only
    np.testing.assert_allclose(raster(az)[away], az_p[away], atol=1e-3)
    if name == "icosphere":  # a full-sphere eye: nothing blind between the poles, the seam included
        assert drawn[np.abs(el_p) < 60].all()
    else:  # the fly's eye: its blind spot behind the head is drawn as blind
        assert not drawn[(np.abs(az_p) > 175) & (np.abs(el_p) < 10)].all()
        assert drawn[(np.abs(az_p) < 90) & (np.abs(el_p) < 45)].all()


# ---- the chase camera --------------------------------------------------------------------------------
def test_chase_camera_projects_where_its_renderer_sees(world):
    """A world point the camera's own ray through pixel (row, col) hits projects back onto that pixel;
    the body sits at the image centre (the camera looks at it), behind and above as configured."""
    anim = AnimationConfig(panel_height=48)
    goal = torch.as_tensor(world.goal_position, dtype=torch.float32)
    with ChaseCamera(world, anim, torch.eye(3), goal) as cam:
        body_r, body_p = torch.eye(3)[None], (goal + torch.tensor([0.2, -0.1, 0.1]))[None]
        r_cam, p_cam = cam.poses(body_r, body_p)
        offset = r_cam[0].T @ (body_p[0].double() - p_cam[0])  # the body in the camera frame
        assert offset[1].abs() < 1e-9 and offset[2].abs() < 1e-9 and offset[0] > 0
        expected = body_p[0].double() + torch.tensor([-anim.chase_distance, 0.0, anim.chase_height]).double()
        torch.testing.assert_close(p_cam[0], expected)
        pixels = torch.tensor([0, 100, 555, 1200, cam.eye.n - 1])
        rays = cam.eye.directions[pixels].float()  # camera frame
        hits = cam.renderer.cast(r_cam.float(), p_cam.float(), rays)
        assert torch.isfinite(hits.t).all()  # all hit the forest or its ground
        points = p_cam.float() + hits.t[0, :, None] * (rays @ r_cam[0].float().T)
        uv = cam.project(r_cam[0], p_cam[0], points.double().numpy())
        rows, cols = np.divmod(pixels.numpy(), cam.width)
        np.testing.assert_allclose(uv, np.stack([cols, rows], 1), atol=1e-3)
        centre = cam.project(r_cam[0], p_cam[0], body_p[0].double().numpy())
        np.testing.assert_allclose(centre, [cam.width / 2 - 0.5, cam.height / 2 - 0.5], atol=1e-6)


def test_chase_camera_frames_change_as_the_body_moves_and_only_then(world):
    anim = AnimationConfig(panel_height=48)
    goal = torch.as_tensor(world.goal_position, dtype=torch.float32)
    r = torch.eye(3).expand(3, 3, 3)
    p = goal + torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.3, 0.2, 0.1]])
    with ChaseCamera(world, anim, torch.eye(3), goal) as cam:
        gray = cam.luminance(r, p)
        frames = cam.frames(r, p)
    assert frames.shape == (3, 48, 64, 3) and frames.dtype == np.uint8
    assert np.array_equal(gray[0], gray[1])  # the same pose, the same picture
    assert np.abs(gray[2] - gray[0]).mean() > 0.02  # 0.4 m further on, the world looks different
    assert np.array_equal(frames[1], frames[0])
    trail = np.all(frames[2] == (255, 210, 0), axis=-1)  # the trajectory so far, drawn in yellow
    assert trail.sum() >= 3 and not np.all(frames[0] == (255, 210, 0), axis=-1).any()


# ---- schedules, recorder, writers --------------------------------------------------------------------
def test_frame_schedule_and_recorder():
    anim = AnimationConfig(fps=10, speed=1.0)
    assert frame_schedule(anim, 0.01, 10.0) == (10, 101)
    assert frame_schedule(AnimationConfig(fps=25, speed=2.0, duration=3.0), 0.01, 10.0) == (8, 38)
    assert frame_schedule(AnimationConfig(fps=120, speed=0.1), 0.01, 0.05) == (1, 6)
    with pytest.raises(ConfigError, match="fps"):
        AnimationConfig(fps=0)

    class Obs:
        def __init__(self, t):
            q = torch.tensor([[1.0, 0, 0, 0], [0, 0, 0, 1.0]])
            self.state = type("S", (), {"q": q, "p": torch.full((2, 3), float(t))})()
            self.y = torch.full((2, 5), float(t))

    rec = FlightRecorder(stride=3, frames=3, body=1)
    for t in range(12):
        rec(t, Obs(t))
    flight = rec.record(0.01)
    np.testing.assert_allclose(flight.t, [0.0, 0.03, 0.06])
    np.testing.assert_allclose(flight.position[:, 0], [0, 3, 6])
    np.testing.assert_allclose(flight.rotation[0], np.diag([-1.0, -1.0, 1.0]), atol=1e-12)  # 180 deg about z


def _frames(n=5, h=30, w=42):
    ramp = np.linspace(0, 255, w, dtype=np.uint8)
    return [np.stack([np.roll(ramp, 5 * i)[None].repeat(h, 0)] * 3, -1) for i in range(n)]


def test_mp4_and_the_gif_fallback_hold_every_frame(tmp_path, monkeypatch):
    import imageio.v2 as imageio

    with open_video(tmp_path / "clip", "mp4", fps=5) as video:
        for frame in _frames(h=31):  # an odd height is padded (yuv420p)
            video.append(frame)
    assert video.path.suffix == ".mp4"
    read = list(imageio.get_reader(video.path).iter_data())  # list(reader): len is inf for a stream
    assert len(read) == 5 and read[0].shape == (32, 42, 3)
    monkeypatch.setattr(video_module, "mp4_available", lambda: False)
    with pytest.warns(UserWarning, match="GIF"):
        video = open_video(tmp_path / "fallback", "mp4", fps=5)
    for frame in _frames():
        video.append(frame)
    path = video.close()
    assert path.suffix == ".gif"
    with Image.open(path) as gif:
        assert gif.n_frames == 5 and gif.size == (42, 30) and gif.info["duration"] == 200
        gif.seek(2)
        # 160 gray levels in the palette; Pillow maps onto it through a coarser colour cache
        assert np.abs(np.asarray(gif.convert("RGB"), int) - _frames()[2]).max() <= 6


def test_gif_goes_into_tensorboard(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from torch.utils.tensorboard import SummaryWriter

    gif = GifFrames(fps=4)
    for frame in _frames():
        gif.append(frame)
    writer = SummaryWriter(str(tmp_path))
    add_gif_summary(writer, "animations/pd", gif.encode())
    writer.close()
    events = EventAccumulator(str(tmp_path))
    events.Reload()
    (image,) = events.Images("animations/pd")
    assert image.encoded_image_string[:6] == b"GIF89a" and (image.width, image.height) == (42, 30)
    with Image.open(io.BytesIO(image.encoded_image_string)) as read:
        assert read.n_frames == 5


# ---- the eval program --------------------------------------------------------------------------------
def test_smoke_eval_writes_one_animation_per_controller(tmp_path):
    """The convergent example of a smoke eval (0.6 s): 7 frames at 10 fps, real time; every row is
    CAPTION + 48 px tall; the chase panel changes while the PD law moves the body and stays as it was
    with no control (the body is at rest)."""
    import imageio.v2 as imageio
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = smoke(
        "--animation.enabled",
        "true",
        "--animation.panel_height",
        "48",
        "--eval.controllers",
        "[pd, none]",
        "--eval.rot_levels_deg",
        "[5.0]",
        "--eval.trans_levels_m",
        "[]",
        "--eval.joint_levels",
        "[]",
        "--eval.trials",
        "1",
    )
    evaluate(cfg, tmp_path, progress=False)
    animations = tmp_path / "animations"
    assert {p.name for p in animations.iterdir()} == {"pd.mp4", "none.mp4", "side_by_side.mp4"}
    width = 3 * 96 + 64 + 3 * 4  # three eye maps (2:1), the chase camera (4:3), gaps
    videos = {
        name: np.stack(list(imageio.get_reader(animations / f"{name}.mp4").iter_data()))
        for name in ("pd", "none")
    }
    for frames in videos.values():
        assert frames.shape == (7, 14 + 48, width, 3)
    side = list(imageio.get_reader(animations / "side_by_side.mp4").iter_data())
    assert len(side) == 7 and side[0].shape == (2 * 62 + 4, width, 3)

    def chase_change(frames):  # the chase panel below its caption, first frame vs last
        panel = frames[:, 14:, -64:].astype(float)
        return np.abs(panel[-1] - panel[0]).mean()

    # measured: 0.28 (PD: the body turned and moved a few mm in 0.6 s; the trail grew) vs 0.02 (no
    # control: H.264's noise alone)
    assert chase_change(videos["pd"]) > 5 * chase_change(videos["none"]) and chase_change(videos["pd"]) > 0.1
    events = EventAccumulator(str(tmp_path / "tb"))
    events.Reload()
    assert {"animations/pd", "animations/none"} <= set(events.Tags()["images"])


def test_fly_program_writes_the_example_of_one_controller(tmp_path, capsys):
    """hebbvision-fly: the convergent example alone, any controller, as a GIF (the fallback format) with
    the frames of animation.fps / speed; one controller: no side-by-side video."""
    from hebbvision.programs.cli import fly_main

    argv = [
        "--config",
        str(SMOKE),
        "--eval.controllers",
        "[pd]",
        "--eval.duration",
        "0.3",
        "--animation.format",
        "gif",
        "--animation.fps",
        "20",
        "--animation.panel_height",
        "32",
        "--out",
        str(tmp_path),
        "--progress",
        "false",
    ]
    assert fly_main(argv) == 0
    assert {p.name for p in tmp_path.iterdir()} == {"pd.gif", "config.yaml", "run.json", ".hebbvision.lock"}
    assert str(tmp_path / "pd.gif") in capsys.readouterr().out
    with Image.open(tmp_path / "pd.gif") as gif:
        assert gif.n_frames == 7 and gif.size == (3 * 64 + 42 + 3 * 4, 14 + 32)  # 0.3 s at 20 fps, t = 0 too
    # the same directory again: refused (nothing lost), unless --overwrite, which replaces the old videos
    assert fly_main(argv) == 2 and "--overwrite" in capsys.readouterr().err
    other = [*argv, "--eval.controllers", "[none]", "--overwrite"]
    assert fly_main(other) == 0
    assert {p.name for p in tmp_path.iterdir() if p.suffix == ".gif"} == {"none.gif"}
    bad = [*argv[:-4], "--animation.fps", "0", "--out", str(tmp_path / "x")]
    assert fly_main(bad) == 2 and not (tmp_path / "x").exists()  # a bad value: one line, status 2
    assert "animation.fps = 0 is not allowed" in capsys.readouterr().err
