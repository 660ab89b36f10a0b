"""The pymunk backend: construction checks, read-back, stops, drive, blow-ups and fidelity to the exact backend."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pymunk
import pytest

import mobman.envs  # noqa: F401  (registers the ids)
from mobman.envs.kinematic_simulator import KinematicSimulator
from mobman.envs.presets import PRESETS, get_robot
from mobman.envs.pymunk_simulator import _NATIVE_ACCESS, _PUBLIC_ACCESS, PymunkSimulator
from tests.benchmark_scripts import load_benchmark

env_speed = load_benchmark("env_speed")

DT = 0.05
ROBOTS = sorted(PRESETS)


def wrapped_difference(a, b, robot) -> np.ndarray:
    return robot.wrap(np.subtract(a, b))


# ------------------------------------------------------------------ construction
@pytest.mark.parametrize(
    "options",
    [
        {"substeps": 0},
        {"substeps": 2.5},
        {"substeps": True},
        {"iterations": -1},
        {"drive_force": 0.0},
        {"drive_force": -5.0},
        {"drive_torque": math.nan},
        {"joint_torque": math.inf},
        {"joint_force": "strong"},
        {"gravity": 9.81},
        {"substeps": 10**400},
        {"substeps": 1001},
        {"iterations": 2**40},
        {"joint_torque": 10**400},
    ],
)
def test_bad_option_raises_value_error_naming_it(options):
    ((name, value),) = options.items()
    with pytest.raises(ValueError, match=name):
        PymunkSimulator(get_robot("paper_3r"), **options)


@pytest.mark.parametrize("stop_margin", [-0.1, math.nan, math.inf, "wide"])
def test_bad_stop_margin_raises_value_error(stop_margin):
    with pytest.raises(ValueError, match="stop_margin"):
        PymunkSimulator(get_robot("paper_3r"), stop_margin=stop_margin)


def test_backend_options_reach_the_simulator_through_gym_make():
    env = gym.make("mobman/Reach3R-v0", backend="pymunk", backend_options={"substeps": 7, "joint_torque": 12.0})
    assert env.unwrapped.simulator.options.substeps == 7
    assert env.unwrapped.simulator.options.joint_torque == 12.0
    with pytest.raises(ValueError, match="substeps"):
        gym.make("mobman/Reach3R-v0", backend="pymunk", backend_options={"substeps": 0})


CORRUPTIONS = {
    "platform mass zero": "object.__setattr__(robot.platform, 'mass', 0.0)",
    "platform mass nan": "object.__setattr__(robot.platform, 'mass', float('nan'))",
    "link mass negative": "object.__setattr__(robot.joints[1], 'mass', -1.0)",
    "link length inf": "object.__setattr__(robot.joints[2], 'length', float('inf'))",
}


@pytest.mark.parametrize("corruption", sorted(CORRUPTIONS))
def test_bad_description_gives_value_error_not_a_chipmunk_abort(corruption):
    # a description altered after its own validation would make Chipmunk abort the process
    script = textwrap.dedent(
        f"""
        from mobman.envs.presets import paper_3r
        from mobman.envs.pymunk_simulator import _NATIVE_ACCESS, _PUBLIC_ACCESS, PymunkSimulator
        robot = paper_3r()
        {CORRUPTIONS[corruption]}
        try:
            PymunkSimulator(robot).reset((0.0, 0.0, 0.0), robot.q_star)
        except ValueError as error:
            print("ValueError:", error)
        """
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "ValueError:" in result.stdout


def test_chipmunk_itself_aborts_on_a_bad_mass():
    # the reason for the guard above: pymunk hands the value to Chipmunk, which kills the process
    script = "import pymunk\npymunk.Body(float('nan'), 1.0)\nprint('survived')"
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert result.returncode != 0
    assert "survived" not in result.stdout


# ------------------------------------------------------------------ reset and read-back
@pytest.mark.parametrize("name", ROBOTS)
def test_reset_reads_back_the_initial_condition(name):
    robot = get_robot(name)
    sim = PymunkSimulator(robot)
    sim.reset((1.5, -0.7, 2.9), robot.q_star)
    assert sim.base_pose == pytest.approx((1.5, -0.7, 2.9), abs=1e-12)
    assert sim.q == pytest.approx(robot.q_star, abs=1e-12)
    assert sim.physics_error is None
    assert sim.constraint_errors()["joint_separation"] < 1e-12


def test_reset_puts_q_beyond_a_stop_on_the_stop_like_the_kinematic_backend():
    robot = get_robot("paper_3r")
    q = (4.0, 3.0, -3.0)
    physics, exact = PymunkSimulator(robot), KinematicSimulator(robot)
    physics.reset((0.0, 0.0, 0.0), q)
    exact.reset((0.0, 0.0, 0.0), q)
    assert physics.q == pytest.approx(exact.q, abs=1e-12)


@pytest.mark.parametrize(
    ("base_pose", "q"),
    [((0.0, 0.0), (0.8, 1.5, 0.5)), ((0.0, math.nan, 0.0), (0.8, 1.5, 0.5)), ((0.0, 0.0, 0.0), (0.8, 1.5))],
)
def test_bad_reset_raises_and_leaves_the_state_unchanged(base_pose, q):
    robot = get_robot("paper_3r")
    sim = PymunkSimulator(robot)
    sim.reset((0.2, 0.1, 0.3), robot.q_star)
    before = (sim.base_pose, sim.q)
    with pytest.raises(ValueError):
        sim.reset(base_pose, q)
    assert (sim.base_pose, sim.q) == before
    sim.step([0.5, 0.0, 0.0, 0.0, 0.0], DT)
    assert sim.base_pose[0] > 0.2


@pytest.mark.parametrize(("u", "dt"), [([0.1, 0.2], DT), ([0.1, math.nan, 0.0, 0.0, 0.0], DT), ([0.0] * 5, 0.0)])
def test_bad_step_raises_and_leaves_the_state_unchanged(u, dt):
    robot = get_robot("paper_3r")
    sim = PymunkSimulator(robot)
    sim.reset((0.0, 0.0, 0.0), robot.q_star)
    before = (sim.base_pose, sim.q)
    with pytest.raises(ValueError):
        sim.step(u, dt)
    assert (sim.base_pose, sim.q) == before


def test_step_before_reset_raises():
    with pytest.raises(ValueError, match="reset"):
        PymunkSimulator(get_robot("paper_3r")).step([0.0] * 5, DT)


def test_same_actions_give_identical_trajectories():
    robot = get_robot("rpr")
    runs = []
    for _ in range(2):
        sim = PymunkSimulator(robot)
        sim.reset((0.0, 0.0, 0.0), robot.q_star)
        for a in env_speed.scripted_actions(robot.action_dim, 60, 3, "random"):
            sim.step(list(a * robot.input_bounds), DT)
        runs.append((sim.base_pose, sim.q))
    assert runs[0] == runs[1]


def test_native_access_is_available_on_the_supported_pymunk():
    # the fast path checks itself against the public properties at import; losing it is a slowdown to notice
    assert _NATIVE_ACCESS is not None


@pytest.mark.parametrize("name", ROBOTS)
def test_native_and_public_access_give_identical_trajectories(name):
    robot = get_robot(name)
    runs = []
    for access in (_NATIVE_ACCESS, _PUBLIC_ACCESS):
        sim = PymunkSimulator(robot)
        sim._access = access
        sim.reset((0.3, -0.2, 0.4), robot.q_star)
        trajectory = []
        for a in env_speed.scripted_actions(robot.action_dim, 60, 5, "random"):
            sim.step(list(1.2 * a * robot.input_bounds), DT)
            trajectory.append((sim.base_pose, sim.q, sim.lateral_slip_speed))
        runs.append(trajectory)
    assert runs[0] == runs[1]


def test_read_back_agrees_with_pymunk_body_properties():
    """The float read-back of a prismatic joint equals pymunk's own frame and velocity transforms."""
    robot = get_robot("rpr")
    sim = PymunkSimulator(robot)
    sim.reset((0.3, -0.2, 0.4), robot.q_star)
    for a in env_speed.scripted_actions(robot.action_dim, 20, 2, "random"):
        sim.step(list(a * robot.input_bounds), DT)
    raw, rates = sim._read_raw(0.0)
    plan = sim._plans[1]
    carrier, body = sim._links[plan.carrier], sim._links[1]
    local = carrier.world_to_local(body.position)
    relative = body.velocity - carrier.velocity_at_world_point(body.position)
    axis = pymunk.Vec2d(*plan.axis).rotated(carrier.angle)
    assert raw[4] == pytest.approx((local - plan.anchor).dot(plan.axis), abs=1e-12)
    assert rates[4] == pytest.approx(relative.dot(axis), abs=1e-12)


def test_space_holds_no_collision_shapes():
    # nothing collides with the robot, so shapes would only cost collision detection
    robot = get_robot("dual_arm")
    sim = PymunkSimulator(robot)
    sim.reset((0.0, 0.0, 0.0), robot.q_star)
    assert len(sim._space.shapes) == 0
    assert len(sim._space.bodies) == 2 + robot.n


def test_angles_stay_wrapped_while_turning_for_long():
    robot = get_robot("paper_3r")
    sim = PymunkSimulator(robot)
    sim.reset((0.0, 0.0, 3.0), (3.0, 0.0, 0.0))
    for _ in range(200):
        sim.step([0.0, 2.0, 2.0, 0.0, 0.0], DT)
        theta, q1 = sim.base_pose[2], sim.q[0]
        assert -math.pi < theta <= math.pi and -math.pi < q1 <= math.pi


# ------------------------------------------------------------------ drive and joints
@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize(
    "u_base", [(1.0, 0.0), (0.5, 1.0), (0.0, 2.0), (-0.8, -0.4)], ids=["straight", "arc", "spin", "reverse"]
)
def test_constant_inputs_follow_the_unicycle(name, u_base):
    """Two seconds of constant inputs: pose within 5 mm / 5 mrad of the exact solution (measured <= 2 mm)."""
    robot = get_robot(name)
    u = [*u_base] + [0.3 * b for b in robot.input_bounds[2:]]
    physics, exact = PymunkSimulator(robot), KinematicSimulator(robot)
    for sim in (physics, exact):
        sim.reset((0.3, -0.2, 0.4), robot.q_star)
    for _ in range(40):
        physics.step(u, DT)
        exact.step(u, DT)
    (x, y, theta), (xe, ye, thetae) = physics.base_pose, exact.base_pose
    assert math.hypot(x - xe, y - ye) < 5e-3
    assert abs(math.remainder(theta - thetae, 2.0 * math.pi)) < 5e-3
    assert np.max(np.abs(wrapped_difference(physics.q, exact.q, robot))) < 0.01


def test_wheels_do_not_slip_sideways():
    """Lateral speed of p_m under random inputs stays a few percent of U_v (measured max 0.03 m/s)."""
    robot = get_robot("paper_3r")
    sim = PymunkSimulator(robot)
    sim.reset((0.0, 0.0, 0.0), robot.q_star)
    slip = []
    for a in env_speed.scripted_actions(robot.action_dim, 200, 0, "random"):
        sim.step(list(a * robot.input_bounds), DT)
        slip.append(sim.lateral_slip_speed)
    assert max(slip) < 0.06 * robot.platform.max_speed
    assert np.mean(slip) < 0.02 * robot.platform.max_speed


def test_weak_drive_lets_the_platform_slip():
    """The grip is a force bound: a drive force far below the arm's reaction lets the wheels slide."""
    robot = get_robot("paper_3r")
    slips = {}
    for force in (5000.0, 5.0):
        sim = PymunkSimulator(robot, drive_force=force)
        sim.reset((0.0, 0.0, 0.0), robot.q_star)
        slip = 0.0
        for a in env_speed.scripted_actions(robot.action_dim, 100, 1, "random"):
            sim.step(list(a * robot.input_bounds), DT)
            slip = max(slip, sim.lateral_slip_speed)
        slips[force] = slip
    assert slips[5.0] > 3.0 * slips[5000.0]


@pytest.mark.parametrize("name", ROBOTS)
def test_arm_overlapping_the_chassis_does_not_collide_with_it(name):
    robot = get_robot(name)
    # fold every limited joint to its stop so links cross each other and the chassis
    q = [math.pi if j.lower is None else j.upper for j in robot.joints]
    sim = PymunkSimulator(robot)
    sim.reset((0.0, 0.0, 0.0), q)
    start = (sim.base_pose, sim.q)
    for _ in range(20):
        sim.step([0.0] * robot.action_dim, DT)
    assert np.allclose(sim.base_pose, start[0], atol=1e-6)
    assert np.allclose(wrapped_difference(sim.q, start[1], robot), 0.0, atol=1e-6)


@pytest.mark.parametrize(("name", "joint"), [("paper_3r", 1), ("paper_3r", 2), ("rpr", 1), ("dual_arm", 3)])
@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_hard_stop_holds_a_joint_stop_margin_outside_its_limit(name, joint, direction):
    robot = get_robot(name)
    stop_margin = 0.1
    sim = PymunkSimulator(robot, stop_margin=stop_margin)
    sim.reset((0.0, 0.0, 0.0), robot.q_star)
    u = [0.0] * robot.action_dim
    u[2 + joint] = direction * robot.input_bounds[2 + joint]
    limit = robot.joints[joint].upper if direction > 0 else robot.joints[joint].lower
    margins = []
    for _ in range(80):
        sim.step(u, DT)
        margins.append(robot.feasible_set.margin(sim.q))
        assert sim.constraint_errors()["stop_overshoot"] < 0.01
    # at the stop (the servo may rest a few mrad short of it), never beyond it
    stop = limit + direction * stop_margin
    assert 0.0 <= direction * (stop - sim.q[joint]) < 5e-3
    assert -stop_margin <= margins[-1] < -stop_margin + 5e-3
    assert sim.constraint_errors()["joint_separation"] < 0.005


def test_a_joint_at_its_stop_does_not_disturb_the_others():
    robot = get_robot("paper_3r")
    physics, exact = PymunkSimulator(robot), KinematicSimulator(robot)
    for sim in (physics, exact):
        sim.reset((0.0, 0.0, 0.0), robot.q_star)
    u = [0.0, 0.0, 0.5, 2.0, 0.0]
    for _ in range(60):
        physics.step(u, DT)
        exact.step(u, DT)
    assert np.max(np.abs(wrapped_difference(physics.q, exact.q, robot))) < 0.01


def test_prismatic_joint_does_not_drift_while_the_arm_spins():
    robot = get_robot("rpr")
    sim = PymunkSimulator(robot)
    sim.reset((0.0, 0.0, 0.0), (0.0, 0.25, 0.0))
    travel = []
    for _ in range(100):
        sim.step([0.0, 0.0, 2.0, 0.0, 0.0], DT)
        travel.append(sim.q[1])
    # a bounded offset (measured 2.8 mm), not a drift (uncorrected, about 1 cm/s outwards)
    assert travel[-1] == pytest.approx(0.25, abs=5e-3)
    assert abs(travel[-1] - travel[49]) < 1e-3


# ------------------------------------------------------------------ blow-ups
def test_absurd_velocity_is_reported_and_the_state_kept():
    robot = get_robot("paper_3r")
    sim = PymunkSimulator(robot)
    sim.reset((0.0, 0.0, 0.0), robot.q_star)
    sim.step([0.2, 0.1, 0.0, 0.0, 0.0], DT)
    good = (sim.base_pose, sim.q)
    sim._links[2].angular_velocity = 1.0e7  # fault injection: what a solver blow-up looks like
    sim.step([0.2, 0.1, 0.0, 0.0, 0.0], DT)
    assert sim.physics_error is not None and "exceeds" in sim.physics_error
    assert (sim.base_pose, sim.q) == good
    sim.step([0.2, 0.1, 0.0, 0.0, 0.0], DT)
    assert (sim.base_pose, sim.q) == good
    sim.reset((0.0, 0.0, 0.0), robot.q_star)
    assert sim.physics_error is None


def test_non_finite_physics_truncates_the_env_with_a_finite_observation():
    env = gym.make("mobman/Reach3R-v0", backend="pymunk")
    env.reset(seed=0)
    env.unwrapped.simulator._platform.velocity = (math.nan, 0.0)  # fault injection
    observation, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert truncated
    assert "non-finite" in info["physics_error"]
    assert np.all(np.isfinite(observation)) and math.isfinite(reward)


# ------------------------------------------------------------------ fidelity
FIDELITY_BOUNDS = {
    # (random, smooth): bound on max ||p_e difference|| [m] over 5 s, about 1.5x the measured figure
    "mobman/Reach3R-v0": (0.22, 0.06),
    "mobman/ReachRPR-v0": (0.35, 0.10),
    "mobman/ReachDualArm-v0": (0.12, 0.035),
}


def rollout_difference(env_id: str, kind: str, seed: int, steps: int, options=None) -> dict[str, float]:
    """Largest end-effector, platform-position and joint differences between the backends [m, m, rad or m]."""
    ee, base, joints, _ = env_speed.difference(env_id, kind, seed, steps, options)
    return {"ee": ee, "base": base, "q": joints}


@pytest.mark.parametrize("env_id", sorted(FIDELITY_BOUNDS))
@pytest.mark.parametrize("kind", ["random", "smooth"])
def test_pymunk_tracks_the_exact_backend_over_five_seconds(env_id, kind):
    bound = FIDELITY_BOUNDS[env_id][0 if kind == "random" else 1]
    for seed in range(2):
        worst = rollout_difference(env_id, kind, seed, 100)
        assert worst["ee"] < bound
        assert worst["base"] < 0.05


def test_tracking_error_grows_when_the_joint_torque_saturates():
    nominal = rollout_difference("mobman/Reach3R-v0", "smooth", 0, 60)
    weak = rollout_difference("mobman/Reach3R-v0", "smooth", 0, 60, {"joint_torque": 0.5})
    assert weak["q"] > 3.0 * nominal["q"]
