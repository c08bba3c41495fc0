"""Agent-steps per second of the second-order dynamics step (RKMK4) for B = 1, 256, 4096.

Prints one JSON line. Target: >= 1e6 agent-steps/s at B = 4096 on 2 cores.
"""

import json
import time

import torch

from hebbvision.body.dynamics import BodyParams, BodyState, RigidBody
from hebbvision.body.geometry import matrix_to_quat, random_rotations
from hebbvision.config import DynamicsConfig


def steps_per_second(batch: int, seconds: float = 1.5) -> float:
    cfg = DynamicsConfig()
    body = RigidBody(BodyParams.from_config(cfg, torch.float32), cfg.dt)
    gen = torch.Generator().manual_seed(0)
    state = BodyState.at_rest(matrix_to_quat(random_rotations(batch, gen)), torch.zeros(batch, 3))
    tau = 1e-13 * torch.randn(batch, 3, generator=gen)
    f = 1e-7 * torch.randn(batch, 3, generator=gen)
    for _ in range(10):
        state = body.step(state, tau, f)
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(20):
            state = body.step(state, tau, f)
        n += 20
    return n * batch / (time.perf_counter() - start)


if __name__ == "__main__":
    result = {"benchmark": "dynamics", "threads": torch.get_num_threads()}
    for b in (1, 256, 4096):
        result[f"agent_steps_per_s_B{b}"] = round(steps_per_second(b))
    result["target_B4096"] = 1_000_000
    result["meets_target"] = result["agent_steps_per_s_B4096"] >= result["target_B4096"]
    print(json.dumps(result))
