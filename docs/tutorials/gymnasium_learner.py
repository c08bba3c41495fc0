"""Tutorial 3: the Gymnasium environment with a learner.

    python docs/tutorials/gymnasium_learner.py             # a minute or two (the clone: -0.18 per step,
                                                           # no control -0.23, the teacher -0.15)
    python docs/tutorials/gymnasium_learner.py --tiny      # seconds (CI)
    python docs/tutorials/gymnasium_learner.py --ppo       # and PPO (pip install stable-baselines3)

The learner here is the simplest one that works from images: behaviour cloning. A vector of bodies flies
under a teacher that sees the true state (``--env.state true`` adds it to the observation: the attitude
error, the position error and the velocities) and acts as a PD law on it; a linear policy from the
image error g - y and ẏ to the action is fitted to the teacher's actions by ridge regression. Then the
teacher, the cloned image policy and no control fly fresh episodes and their mean returns are printed.
Any Gymnasium learner takes the same environment (``--ppo`` runs PPO from Stable-Baselines3 on the
single-body form for a few thousand steps, if it is installed).
"""

from __future__ import annotations

import argparse
import importlib.util

import gymnasium
import numpy as np

import hebbvision  # noqa: F401  (registers hebbvision/PoseStabilization-v0)

ENV_ID = "hebbvision/PoseStabilization-v0"


def teacher(obs: dict, k_p: float = 1.0, k_d: float = 1.4) -> np.ndarray:
    """PD on the true state (B, 12) = [phi, p_b, omega, v]: the commanded accelerations as normalized
    actions (an action of 1 is env.max_angular = 10 rad/s^2, env.max_linear = 2 m/s^2)."""
    phi, p, omega, v = np.split(obs["state"], 4, axis=-1)
    angular, linear = -(k_p * phi + k_d * omega), -(k_p * p + k_d * v)
    return np.clip(np.concatenate([angular / 10.0, linear / 2.0], axis=-1), -1, 1)


def features(obs: dict) -> np.ndarray:
    """What the cloned policy sees: the image error and the image motion, and a constant."""
    y, y_dot, goal = obs["y"], obs["y_dot"], obs["goal"]
    return np.concatenate([goal - y, y_dot, np.ones((len(y), 1))], axis=-1)


def rollout(envs, policy, steps: int, seed: int) -> tuple[float, list, list]:
    """Mean return per step over the bodies, and the (features, teacher action) pairs seen."""
    obs, _ = envs.reset(seed=seed)
    total, xs, targets = 0.0, [], []
    for _ in range(steps):
        xs.append(features(obs))
        targets.append(teacher(obs))
        obs, reward, _, _, _ = envs.step(policy(obs))
        total += float(np.mean(reward))
    return total / steps, xs, targets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", action="store_true", help="a small eye and short episodes: seconds")
    parser.add_argument("--ppo", action="store_true", help="also run Stable-Baselines3's PPO (if installed)")
    args = parser.parse_args()
    small_eye = ["--eye.name", "icosphere", "--eye.subdivisions", "2"]  # 162 ommatidia
    overrides = [
        *small_eye,
        "--env.state",
        "true",
        "--env.max_rot_deg",
        "10",
        "--env.max_trans_m",
        "0.2",
        "--env.duration",
        "2" if args.tiny else "5",
    ]
    bodies, steps = (8, 60) if args.tiny else (64, 300)
    envs = gymnasium.make_vec(ENV_ID, num_envs=bodies, config="smoke", overrides=overrides)

    # 1. fly under the teacher, with exploration noise, and record what it does
    rng = np.random.default_rng(0)

    def explore(o):
        return np.clip(teacher(o) + 0.2 * rng.standard_normal((bodies, 6)), -1, 1)

    _, xs, targets = rollout(envs, explore, steps, seed=0)
    x, target = np.concatenate(xs), np.concatenate(targets)
    # 2. ridge regression: the linear image policy closest to the teacher
    weights = np.linalg.solve(x.T @ x + 1e-3 * len(x) * np.eye(x.shape[1]), x.T @ target)
    cloned = lambda o: np.clip(features(o) @ weights, -1, 1)  # noqa: E731
    fitted = x @ weights
    cosine = np.sum(fitted * target) / (np.linalg.norm(fitted) * np.linalg.norm(target))
    print(f"fitted {weights.size} weights on {len(x)} samples; cosine to the teacher's actions {cosine:.2f}")
    # 3. fresh episodes (another seed): the teacher, the cloned policy, no control
    for name, policy in (
        ("teacher (true state)", teacher),
        ("cloned (images only)", cloned),
        ("no control", lambda o: np.zeros((bodies, 6))),
    ):
        mean_return = rollout(envs, policy, steps, seed=1)[0]
        print(f"{name:>22}: mean reward per step {mean_return:.3f}")
    envs.close()

    if args.ppo:
        if importlib.util.find_spec("stable_baselines3") is None:
            print("--ppo: stable-baselines3 is not installed (pip install stable-baselines3)")
            return
        from stable_baselines3 import PPO

        env = gymnasium.make(ENV_ID, config="smoke", overrides=overrides)
        env = gymnasium.wrappers.FlattenObservation(env)
        PPO("MlpPolicy", env, n_steps=256, verbose=0).learn(2048 if args.tiny else 20_000)
        print("PPO: trained")


if __name__ == "__main__":
    main()
