"""The Gymnasium environment: gymnasium's checker on the single form, the vector form over the batched
simulator (seeding, next-step autoreset that leaves the other bodies untouched), action units, reward
and termination, the chase-camera render, and the PD law and a loaded checkpoint driven through the
environment reproducing the eval program's closed loops from the same initial conditions."""

import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from hebbvision import load_config
from hebbvision.animation import ChaseCamera
from hebbvision.control import law_from_config
from hebbvision.envs import ENV_ID, PoseStabilizationEnv, PoseStabilizationVectorEnv
from hebbvision.evaluation import Level, closed_loop, initial_poses
from hebbvision.eye.faults import eye_from_config
from hebbvision.runs.checkpoint import load_controller
from hebbvision.scenes import world_from_config
from hebbvision.sim.simulator import Simulator

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke.yaml"
SMALL_EYE = ["--eye.name", "icosphere", "--eye.subdivisions", "1"]


def smoke(*overrides):
    return load_config(SMOKE, list(overrides))


pytestmark = pytest.mark.usefixtures("one_thread")  # small batches: see conftest


@pytest.fixture(scope="module")
def world():
    return world_from_config(smoke().world)  # built once: the forest is the slow part


def test_gymnasium_env_checker_passes_on_the_single_form(world):
    env = gymnasium.make(ENV_ID, config=smoke(*SMALL_EYE), world=world, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)  # with a spec: it also makes the env again for each render mode
    checker = [str(w.message) for w in caught if "gymnasium" in w.filename]
    assert checker == []
    assert isinstance(env.unwrapped, PoseStabilizationEnv)
    obs, info = env.reset(seed=0)
    assert set(obs) == {"y", "y_dot", "goal"} and obs["y"].shape == (42,) and obs["y"].dtype == np.float32
    assert 0 <= info["rot_err_deg"] <= 30 and 0 <= info["trans_err_m"] <= 0.5 and not info["collided"]
    env.close()


def test_vector_form_is_one_batch_seeded_by_reset(world):
    cfg = smoke(*SMALL_EYE, "--env.state", "true")
    envs = gymnasium.make_vec(ENV_ID, num_envs=3, config=cfg, world=world)
    assert isinstance(envs.unwrapped, PoseStabilizationVectorEnv) and envs.unwrapped.core.sim.state is None
    assert envs.observation_space["y"].shape == (3, 42) and envs.action_space.shape == (3, 6)
    first, _ = envs.reset(seed=7)
    again, info = envs.reset(seed=7)
    other, _ = envs.reset(seed=8)
    assert all(np.array_equal(first[k], again[k]) for k in first)
    assert not np.array_equal(first["y"], other["y"])
    assert info["_rot_err_deg"].all() and info["rot_err_deg"].shape == (3,)
    envs.reset(seed=7)
    state = envs.unwrapped.core.relative_state()  # phi = Log(r_goal^T r): its norm is the rotation error
    angle = state[:, :3].norm(dim=-1).numpy()
    np.testing.assert_allclose(np.degrees(angle), info["rot_err_deg"], atol=1e-3)
    envs.close()


def test_autoreset_resets_only_the_terminated_body(world):
    """Body 0 gets a force that throws it out of the flight box: it terminates (left_box or diverged),
    with the termination reward; on the next step it is reset (reward 0, y_dot 0, a fresh start) while
    bodies 1 and 2 fly on exactly as in a run where body 0 was left alone."""
    cfg = smoke(*SMALL_EYE, "--env.actions", "units")
    runs = {}
    for name in ("calm", "thrown"):
        envs = PoseStabilizationVectorEnv(3, config=cfg, world=world)
        obs, _ = envs.reset(seed=11)
        history = [obs]
        for t in range(4):
            actions = np.zeros((3, 6), np.float32)
            if name == "thrown" and t == 0:
                actions[0, 3:] = [0.1, 0, 0]  # 0.1 N on 1 mg: 5 m in one step of 10 ms
            obs, reward, terminated, _, info = envs.step(actions)
            history.append(obs)
            runs[(name, t)] = reward, terminated, info
            if name == "thrown" and t == 1:  # just reset: body 0's start, as a fresh simulator sees it
                start = envs.core.sim.state[0]
        runs[name] = history
        envs.close()
    reward, terminated, info = runs[("thrown", 0)]
    assert terminated.tolist() == [True, False, False] and (info["left_box"][0] or info["diverged"][0])
    assert reward[0] <= smoke().env.termination_reward
    reward, terminated, info = runs[("thrown", 1)]  # the autoreset step
    assert reward[0] == 0.0 and not terminated[0] and (runs["thrown"][2]["y_dot"][0] == 0).all()
    assert info["trans_err_m"][0] <= 0.5 and info["rot_err_deg"][0] <= 30
    with Simulator(cfg, world=world) as sim:
        fresh = sim.reset(start.rotation, start.p, nearness=False)
    np.testing.assert_allclose(runs["thrown"][2]["y"][0], fresh.y[0].numpy(), atol=1e-6)
    for calm, thrown in zip(runs["calm"], runs["thrown"]):
        for key in calm:
            np.testing.assert_array_equal(calm[key][1:], thrown[key][1:])


def test_normalized_actions_reward_and_collision(world):
    """An action of 1 about x is max_angular rad/s^2 (|I| x it, a torque); the reward is minus the
    pose error; a body within collision_distance of a surface has collided."""
    cfg = smoke(*SMALL_EYE, "--env.state", "true", "--dynamics.damping_rot", "0")
    env = PoseStabilizationEnv(cfg, world=world)
    env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(np.array([1, 0, 0, 0, 0, 0], np.float32))
    omega = obs["state"][6:9]
    np.testing.assert_allclose(omega, [cfg.env.max_angular * cfg.dynamics.dt, 0, 0], rtol=1e-4, atol=1e-6)
    assert reward == pytest.approx(-(np.radians(info["rot_err_deg"]) + info["trans_err_m"]), rel=1e-6)
    assert not terminated and not truncated
    env.close()
    goal = world.goal_position  # 1 m above the forest floor
    env = PoseStabilizationEnv(smoke(*SMALL_EYE, "--env.collision_distance", "1.2"), world=world)
    env.reset(options={"rotation": np.eye(3), "position": goal})
    _, reward, terminated, _, info = env.step(np.zeros(6, np.float32))
    assert terminated and info["collided"] and not info["left_box"] and reward < -900
    env.close()


def test_render_returns_the_chase_camera_frame(world):
    cfg = smoke(*SMALL_EYE, "--animation.panel_height", "48", "--env.max_linear", "20")
    env = PoseStabilizationEnv(cfg, render_mode="rgb_array", world=world)
    env.reset(seed=0)
    before = env.render()
    for _ in range(20):
        env.step(np.array([0, 0, 0, 1, 1, 0], np.float32))  # 20 m/s^2 forward and left: 0.4 m in 0.2 s
    after = env.render()
    assert before.shape == after.shape == (48, 64, 3) and before.dtype == np.uint8
    s = env.unwrapped.core.sim.state
    goal = env.unwrapped.core.goal
    with ChaseCamera(world, cfg.animation, goal.rotation, goal.position) as cam:
        trail = np.stack(env.unwrapped.core.trails[0])
        np.testing.assert_array_equal(after, cam.frames(s.rotation, s.p, trails=[trail])[0])
    assert np.abs(after.astype(float) - before).mean() > 1.0
    env.close()


# ---- the environment's API reproduces the eval program's closed loops ------------------------------------
def _through_env(cfg, world, controller, r, p, steps):
    """``controller`` driven through the vector env's API (numpy in, numpy out) -> per-step errors."""
    envs = PoseStabilizationVectorEnv(len(r), config=cfg, world=world)
    obs, info = envs.reset(options={"rotation": r.numpy(), "position": p.numpy()})
    rot, trans = [info["rot_err_deg"]], [info["trans_err_m"]]
    for _ in range(steps):
        tau, f = controller(*(torch.from_numpy(obs[k]) for k in ("y", "y_dot", "goal")))
        obs, _, terminated, truncated, info = envs.step(torch.cat([tau, f], -1).numpy())
        assert not terminated.any() and not truncated.any()
        rot.append(info["rot_err_deg"])
        trans.append(info["trans_err_m"])
    state = envs.unwrapped.core.sim.state
    envs.close()
    return np.stack(rot), np.stack(trans), state


def _compare_with_eval(cfg, world, controller, servoes: bool):
    with Simulator(cfg, world=world) as sim:  # the eval program's loop on the same starts
        goal = sim.goal()
        r, p = initial_poses(sim, goal, Level("joint", 10.0, 0.3), 4, cfg.run.seed)
        traj = closed_loop(sim, controller, r, p, cfg.eval.duration, goal=goal)
        eval_state = sim.state
    rot, trans, state = _through_env(cfg, world, controller, r, p, len(traj.t) - 1)
    np.testing.assert_array_equal(rot, traj.rot_err_deg.double().numpy())
    np.testing.assert_array_equal(trans, traj.trans_err_m.double().numpy())
    for key in ("q", "p", "omega", "v"):
        torch.testing.assert_close(getattr(state, key), getattr(eval_state, key), rtol=0, atol=0)
    assert float(eval_state.omega.abs().min()) > 0  # every body moved: not a trivial match
    if servoes:  # the PD law turns back within 0.6 s; a 32-episode smoke checkpoint hardly does
        assert float(traj.rot_err_deg[-1].max()) < 9.0


def test_pd_law_through_the_env_reproduces_the_eval_closed_loop(world):
    cfg = smoke("--env.actions", "units")
    _compare_with_eval(cfg, world, law_from_config(cfg, eye_from_config(cfg.eye), "pd"), servoes=True)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    out = tmp_path_factory.mktemp("boot")
    cmd = [
        sys.executable,
        "train.py",
        "--config",
        str(SMOKE),
        "--bootstrap.force_worlds",
        "main",
        "--bootstrap.log_every",
        "100",
        "--bootstrap.checkpoint_every",
        "100",
        "--out",
        str(out),
        "--progress",
        "false",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out / "checkpoint.safetensors"


def test_checkpoint_through_the_env_reproduces_the_eval_closed_loop(world, checkpoint):
    cfg = smoke("--env.actions", "units")
    controller = load_controller(checkpoint, eye=eye_from_config(cfg.eye), precision=cfg.control.precision)
    _compare_with_eval(cfg, world, controller, servoes=False)
