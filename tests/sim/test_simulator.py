"""The batched simulator: resets clear of surfaces, y_dot as the eye's finite difference, both orders."""

import multiprocessing

import pytest
import torch
from conftest import cast_every_body, config_path

from hebbvision import NonFiniteStateError, load_config
from hebbvision.body.geometry import rotation_distance
from hebbvision.sim.episodes import MAX_OMEGA, Start, _open_loop, constant, fly
from hebbvision.sim.simulator import Simulator

SMALL = ["--render.backend", "embree", "--optics.subrays", "2", "--sim.batch_size", "4"]


@pytest.fixture(scope="module")
def sim():
    with Simulator(load_config(config_path("smoke"), SMALL)) as s:
        yield s


def test_random_poses_are_clear_of_surfaces(sim):
    r, p = sim.random_free_poses(32, torch.Generator().manual_seed(0))
    lo, hi = (torch.as_tensor(b) for b in sim.world.flight_box)
    assert ((p >= lo) & (p <= hi)).all()
    dense = torch.nn.functional.normalize(
        torch.randn(2000, 3, generator=torch.Generator().manual_seed(1)), dim=-1
    )
    t = sim.renderer.cast(r, p, dense).t
    assert t.min() > 0.8 * sim.cfg.sim.clearance  # 256 probes vs 2000 rays: allow a little slack


def test_reset_then_step_reports_finite_difference(sim):
    r, p = sim.random_free_poses(4, torch.Generator().manual_seed(2))
    obs0 = sim.reset(r, p)
    assert obs0.y.shape == (4, sim.eye.n) and (obs0.y_dot == 0).all()
    levels = obs0.y * 255
    assert torch.allclose(levels, levels.round(), atol=1e-4)  # 8-bit luminance
    tau = 2e-13 * torch.randn(4, 3, generator=torch.Generator().manual_seed(3))
    obs1 = sim.step(tau, torch.zeros(4, 3))
    torch.testing.assert_close(obs1.y_dot, (obs1.y - obs0.y) / sim.dt)
    assert (obs1.state.omega.norm(dim=-1) > 0).all()
    assert (obs1.mu >= 0).all() and (obs1.mu > 0).any()


def test_goal_image_is_the_rest_image_at_the_goal(sim):
    goal = sim.goal()
    obs = sim.reset(goal.rotation[None], goal.position[None])
    torch.testing.assert_close(obs.y[0], goal.y)
    for _ in range(3):  # at rest nothing changes: the filtered, quantized image stays the goal image
        obs = sim.step(torch.zeros(1, 3), torch.zeros(1, 3))
    torch.testing.assert_close(obs.y[0], goal.y)
    assert obs.y_dot.abs().max() == 0


def test_first_order_moves_as_commanded():
    cfg = load_config(config_path("smoke"), [*SMALL, "--dynamics.order", "first"])
    with Simulator(cfg) as sim:
        goal = sim.goal()
        sim.reset(goal.rotation[None], goal.position[None])
        omega = torch.tensor([[0.0, 0.0, 1.0]])
        for _ in range(10):
            obs = sim.step(omega, torch.zeros(1, 3))
        angle = rotation_distance(goal.rotation[None], obs.state.rotation)
        torch.testing.assert_close(angle, torch.tensor([10 * cfg.dynamics.dt]), rtol=1e-5, atol=1e-6)


def test_nan_command_names_the_body(sim):
    r, p = sim.random_free_poses(3, torch.Generator().manual_seed(4))
    sim.reset(r, p)
    tau = torch.zeros(3, 3)
    tau[1, 2] = float("nan")
    with pytest.raises(NonFiniteStateError, match=r"indices \[1\]"):
        sim.step(tau, torch.zeros(3, 3))


def test_permuted_eye_and_mesh_world_from_config(tmp_path):
    from hebbvision.scenes import get_world

    path = tmp_path / "house.ply"
    get_world("house").to_trimesh().export(path)
    cfg = load_config(
        config_path("smoke"),
        [*SMALL, "--eye.permute_seed", "7", "--world.name", "mesh", "--world.path", str(path)],
    )
    with Simulator(cfg) as sim:
        assert sim.eye.permutation is not None and sim.world.n_faces == get_world("house").n_faces
        assert sim.goal().y.shape == (1398,)


def test_a_mesh_that_does_not_load_is_a_clear_error(tmp_path):
    from hebbvision.scenes import WorldLoadError

    bad = tmp_path / "broken.obj"
    bad.write_text("this is not a mesh\n")
    cfg = load_config(config_path("smoke"), [*SMALL, "--world.name", "mesh", "--world.path", str(bad)])
    with pytest.raises(WorldLoadError, match=r"broken\.obj"):
        Simulator(cfg)


class CastEveryBody(Simulator):
    """The reference: every body cast at every step, held or not."""

    def _render(self, nearness):
        return cast_every_body(self, nearness)


def test_held_bodies_stay_put_and_are_not_cast_again(sim):
    """Stopped bodies are held until reset whatever they are commanded; after one render at the rest
    pose their view is reused: every observation equals the simulator that casts every body every step,
    and the renderer sees only the moving bodies."""
    cast = []
    render = sim.renderer.render
    sim.renderer.render = lambda r, p, nearness=True: cast.append(len(r)) or render(r, p, nearness)
    gen = torch.Generator().manual_seed(4)
    r, p = sim.random_free_poses(4, gen)
    torques = 3e-13 * torch.randn(8, 4, 3, generator=gen)
    forces = 2e-6 * torch.randn(8, 4, 3, generator=gen)
    with CastEveryBody(sim.cfg) as ref:
        try:
            for s in (sim, ref):
                s.reset(r, p)
            for t in range(8):
                before = [s.state for s in (sim, ref)]
                obs, want = (s.step(torques[t], forces[t]) for s in (sim, ref))
                if t == 1:
                    for s in (sim, ref):
                        s.stop(torch.tensor([False, True, False, True]))
                if t == 2:  # as a runaway step: back to the pose before the step
                    for s, b in zip((sim, ref), before):
                        s.stop(torch.tensor([True, False, False, False]), b)
                if t == 5:
                    for s in (sim, ref):
                        s.reset_bodies(torch.tensor([False, True, False, False]), r[1:2], p[1:2])
                for name in ("y", "y_dot", "mu"):
                    assert torch.equal(getattr(obs, name), getattr(want, name)), (t, name)
                for name in ("q", "p", "omega", "v"):
                    assert torch.equal(getattr(obs.state, name), getattr(want.state, name)), (t, name)
                if t == 4:
                    held = sim.state.p[[0, 1, 3]]
            assert torch.equal(sim.state.p[[0, 3]], held[[0, 2]])  # commanded every step, never moved
            assert not torch.equal(sim.state.p[2], p[2])
        finally:
            sim.renderer.render = render
    # reset; steps 0-1 all; 2: 1, 3 at rest (all 4); 3: 0 at rest (0, 2); 4-5: 2 only; reset_bodies 1;
    # 6-7: 1 (released) and 2
    assert cast == [4, 4, 4, 4, 2, 1, 1, 1, 2, 2], cast


def test_the_previous_world_keeps_its_renderer_and_older_ones_are_closed(monkeypatch):
    from hebbvision.scenes import get_world

    with Simulator(load_config(config_path("smoke"), SMALL)) as s:
        main, a, b = s.world, get_world("random", seed=3), get_world("random", seed=4)
        closed = []
        first = s.renderer
        s.set_world(a)
        rend_a = s.renderer
        monkeypatch.setattr(rend_a, "close", lambda: closed.append("a"))
        s.set_world(main)  # back: the kept renderer, not a new one
        assert s.renderer is first and not closed
        s.set_world(b)  # main's renderer is kept now, a's (older) is closed
        rend_b = s.renderer
        assert closed == ["a"] and s._renderers.parked[1] is first and rend_b not in (first, rend_a)
        poses = s.random_free_poses(2, torch.Generator().manual_seed(0))
        y_b = s.reset(*poses).y
        s.set_world(main)
        s.set_world(b)  # b was the previous world: its renderer again, rendering the same
        assert s.renderer is rend_b
        torch.testing.assert_close(s.reset(*poses).y, y_b, rtol=0, atol=0)


def test_a_prepared_world_is_ready_and_takes_the_parked_worlds_workers():
    """``prepare_world`` builds a world's renderer, parked, with workers; the workers are the parked
    world's own (no fork), and what they render is what a fresh simulator of that world renders."""
    from hebbvision.scenes import get_world

    cfg = load_config(config_path("smoke"), ["--render.backend", "embree-mp", "--render.workers", "1"])
    main, a, b = get_world("forest", seed=0), get_world("random", seed=3), get_world("random", seed=4)
    poses = None
    with Simulator(cfg, world=main) as s:
        s.set_world(a)
        s.renderer.start_workers()
        worker = [c.pid for c in multiprocessing.active_children()]
        s.set_world(main)  # a is parked, with its worker
        s.prepare_world(main)  # flown in: a no-op
        s.prepare_world(a)  # parked already: a no-op
        assert s._renderers.parked[0] is a and [c.pid for c in multiprocessing.active_children()] == worker
        s.prepare_world(b)  # b's renderer takes a's worker: started, no new process
        assert s._renderers.parked[0] is b and [c.pid for c in multiprocessing.active_children()] == worker
        s.set_world(b)
        poses = s.random_free_poses(3, torch.Generator().manual_seed(0))
        seen = [s.reset(*poses).y, s.step(torch.ones(3, 3), torch.zeros(3, 3)).y]
    with Simulator(cfg, world=b) as fresh:
        expected = [fresh.reset(*poses).y, fresh.step(torch.ones(3, 3), torch.zeros(3, 3)).y]
    for got, want in zip(seen, expected):
        torch.testing.assert_close(got, want, rtol=0, atol=0)
    assert multiprocessing.active_children() == []


def _flown(sim, r, p, policy, keep):
    """fly() 5 steps -> (flight, [(t, obs)] seen, alongside calls, views cast, final state, last y)."""
    seen, calls, cast_before = [], [], sim.views_cast
    flight = fly(
        sim,
        Start(r, p),
        5,
        policy,
        keep=keep,
        nearness=True,
        observe=lambda t, obs: seen.append((t, obs)),
        alongside=lambda: calls.append(1),
    )
    return flight, seen, calls, sim.views_cast - cast_before, sim.state, sim.photoreceptors.y.clone()


@pytest.mark.parametrize("backend", ["embree", "embree-mp"])
def test_an_open_loop_flight_renders_at_once_and_matches_step_by_step(backend):
    """``fly`` with a constant policy (``constant_trajectory`` then ``fly_states``: one render) gives the
    observations, records, final state and view count of the step-by-step loop, bit for bit."""
    options = ["--render.backend", backend, "--optics.subrays", "2", "--render.workers", "1"]
    cfg = load_config(config_path("smoke"), options)
    with Simulator(cfg) as sim:
        gen = torch.Generator().manual_seed(3)
        r, p = sim.random_free_poses(6, gen)
        tau = 3 * cfg.bootstrap.torque_std * torch.randn(6, 3, generator=gen)  # a bootstrap batch's commands
        f = 3 * cfg.bootstrap.force_std * torch.randn(6, 3, generator=gen)
        keep = ("y", "y_dot", "mu", "omega", "v", "rotation", "p")
        fast = _flown(sim, r, p, constant(tau, f), keep)
        slow = _flown(sim, r, p, lambda obs: (tau, f), keep)  # a plain function: the stepped loop
        assert not fast[0].diverged.any() and not slow[0].diverged.any()  # so the fast path was taken
        for name in keep:
            assert torch.equal(fast[0].records[name], slow[0].records[name]), name
        assert [t for t, _ in fast[1]] == [t for t, _ in slow[1]] == list(range(6))
        for (_, a), (_, b) in zip(fast[1], slow[1]):
            assert torch.equal(a.y, b.y) and torch.equal(a.y_dot, b.y_dot) and torch.equal(a.mu, b.mu)
        assert fast[2] == slow[2] == [1] and fast[3] == slow[3] == 36
        assert torch.equal(fast[4].q, slow[4].q) and torch.equal(fast[5], slow[5])
        assert not torch.equal(fast[0].records["p"][-1], fast[0].records["p"][0])  # the bodies moved


def test_an_open_loop_flight_that_runs_away_is_flown_again_step_by_step(sim):
    """A body whose speed runs away in the open-loop trajectory: ``fly`` flies step by step instead,
    whose guards stop and mark it, as for any policy."""
    r, p = sim.random_free_poses(3, torch.Generator().manual_seed(4))
    tau = torch.zeros(3, 3)
    tau[1, 0] = 1e9  # spins past MAX_OMEGA within a step
    states = sim.constant_trajectory(r, p, tau, torch.zeros(3, 3), 3)
    assert [bool(s.omega[1].norm() > MAX_OMEGA) for s in states[1:]] == [True] * 3
    assert _open_loop(sim, Start(r, p), 3, constant(tau, torch.zeros(3, 3)), False, None) is None
    flights = [
        fly(sim, Start(r, p), 3, policy, keep=("y",))
        for policy in (constant(tau, torch.zeros(3, 3)), lambda obs: (tau, torch.zeros(3, 3)))
    ]
    assert flights[0].diverged.tolist() == flights[1].diverged.tolist() == [False, True, False]
    assert torch.equal(flights[0].records["y"], flights[1].records["y"])
