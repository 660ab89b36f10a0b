"""What the env accepts at its boundary, and what it refuses before anything changes."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec
from gymnasium.error import ResetNeeded

import mobman.envs
from mobman.envs import GoalConditionedMobileManipulatorEnv, Joint, MobileManipulatorEnv, RobotDescription, presets
from mobman.envs.mobile_manipulator import MAX_DT, MIN_DT
from mobman.envs.observation import EXTENT_BOUND, WORKSPACE_BOUND

BACKENDS = ("kinematic", "pymunk")
W = WORKSPACE_BOUND
HUGE = 10**400
START = {"base_pose": (0.0, 0.0, 0.0), "q": (0.0, 1.0, 1.0)}


def custom_robot() -> RobotDescription:
    """A tree with a prismatic joint, an offset mount, linear constraints and a platform of its own."""
    return RobotDescription(
        joints=(
            Joint("revolute", 0.3, name="base", mass=1.5),
            Joint("prismatic", 0.3, lower=0.0, upper=0.4, max_velocity=0.5, name="slide"),
            Joint("revolute", 0.35, lower=-2.0, upper=2.0, name="wrist"),
            Joint("revolute", 0.25, lower=-1.5, upper=1.5, parent=0, mount=(0.1, 0.15), name="side"),
        ),
        q_star=(0.6, 0.2, 1.2, 0.4),
        axle_offset=0.05,
        tips=((2, 0.75), (3, 0.25)),
        linear_A=((0.0, 0.0, 1.0, 1.0),),
        linear_b=(2.5,),
        platform=mobman.envs.Platform(max_speed=0.8, mass=12.0),
        name="custom_tree",
    )


def twins(env_id: str, backend: str, seed: int = 3, steps: int = 4):
    """Two unwrapped envs in the same state after the same seeded reset and actions."""
    envs = [gym.make(env_id, backend=backend).unwrapped for _ in range(2)]
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps + 5, envs[0].action_space.shape[0]))
    for env in envs:
        env.reset(seed=seed)
        for action in actions[:steps]:
            env.step(action)
    return envs, actions[steps:]


def frozen(env) -> tuple:
    """Everything observable about an env's state: render state, observation and generator state."""
    state = env.render_state()
    state = {key: np.array(value).tolist() for key, value in state.items()}
    observation = env._observation()
    flat = (
        np.concatenate([observation[k] for k in sorted(observation)]) if isinstance(observation, dict) else observation
    )
    return state, flat.tolist(), env._initial_condition, env.np_random.bit_generator.state


# ------------------------------------------------------------------ item 1: a refused reset changes nothing
REACH_BAD_OPTIONS = [
    {"goal": (math.nan, 0.0)},
    {"base_pose": (0.5, 0.5, 0.0), "q": (0.1, 0.2, 0.3), "goal": (math.nan, 0.0)},  # valid start, bad goal
    {"base_pose": (0.5, 0.5, 0.0), "goal": (1e6, 1e6)},
    {"base_pose": (1e300, 0.0, 0.0)},
    {"base_pose": (0.0, 0.0, 0.0), "q": (0.1, 0.2)},
    {"q": (0.1, 0.2, 0.3), "goal": (HUGE, 0.0)},
    {"base_pose": (0.0, 0.0, 0.0), "target": (0.0, 0.0)},
    {"base_pose": "abc"},
]
PATH_BAD_OPTIONS = [
    {"base_pose": (0.0, 0.0, 0.0), "path_origin": (1e6, 0.0)},
    {"base_pose": (0.0, 0.0, 0.0), "path_angle": math.nan},
    {"q": (0.1, 0.2, 0.3), "path_angle": "north"},
    {"path_origin": (0.0, 0.0), "path_angle": HUGE},
    {"path_origin": (W - 0.5, 0.0)},  # the figure eight (1.2 m radius) would leave the workspace
    {"goal": (1.0, 1.0)},
]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(
    ("env_id", "options"),
    [("mobman/Reach3R-v0", o) for o in REACH_BAD_OPTIONS] + [("mobman/PathFollow3R-v0", o) for o in PATH_BAD_OPTIONS],
)
def test_a_refused_reset_leaves_the_env_exactly_as_it_was(env_id, backend, options):
    (env, twin), actions = twins(env_id, backend)
    before = frozen(env)
    with pytest.raises(ValueError, match="reset option"):
        env.reset(seed=99, options=options)
    assert frozen(env) == before
    for action in actions:  # the episode goes on as in the twin that never saw the refused reset
        expected, result = twin.step(action), env.step(action)
        np.testing.assert_array_equal(result[0], expected[0])
        assert result[1:4] == expected[1:4]


def test_reset_options_that_are_not_a_dict_are_refused_first():
    (env, _), _ = twins("mobman/Reach3R-v0", "kinematic")
    before = frozen(env)
    with pytest.raises(ValueError, match=r"reset options must be a dict, got \[\('goal'"):
        env.reset(options=[("goal", (0.0, 0.0))])
    assert frozen(env) == before


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_start_that_cannot_be_drawn_leaves_the_env_as_it_was(backend):
    """goal_distance leaves no set-point beyond the reach: the draw fails after the robot was placed; undone."""
    env = MobileManipulatorEnv(backend=backend, goal_distance=(0.2, 0.4))
    twin = MobileManipulatorEnv(backend=backend, goal_distance=(0.2, 0.4))
    for item in (env, twin):
        item.reset(seed=0, options={**START, "goal": (2.0, 2.0)})
        item.step(np.full(5, 0.5))
    before = frozen(env)
    with pytest.raises(ValueError, match="goal_distance"):
        env.reset(options={"base_pose": (0.0, 0.0, 0.0)})
    assert frozen(env) == before
    np.testing.assert_array_equal(env.step(np.full(5, -0.5))[0], twin.step(np.full(5, -0.5))[0])


def test_a_refused_first_reset_still_needs_a_reset():
    env = MobileManipulatorEnv(backend="kinematic")
    with pytest.raises(ValueError, match="reset option 'goal'"):
        env.reset(seed=0, options={"goal": (math.nan, 0.0)})
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(5))
    env.reset(seed=0)
    env.step(np.zeros(5))


# ------------------------------------------------------------ item 2: what the observation space holds
@pytest.mark.parametrize(
    ("env_id", "options", "message"),
    [
        ("mobman/Reach3R-v0", {"base_pose": (1e300, 0.0, 0.0)}, r"'base_pose' must lie inside .* got \[1e\+300, 0.0"),
        ("mobman/Reach3R-v0", {"base_pose": (0.0, -1000.5, 0.0)}, r"'base_pose' .* \|x\|, \|y\| <= 1000 m"),
        ("mobman/Reach3R-v0", {"goal": (1e39, 0.0)}, r"'goal' must lie inside .* got \[1e\+39, 0.0\]"),
        ("mobman/Reach3R-v0", {"goal": (1e6, 1e6)}, r"'goal' must lie inside .* got \[1000000.0, 1000000.0\]"),
        ("mobman/PathFollow3R-v0", {"path_origin": (0.0, 999.5)}, r"'path_origin' must lie at least 1.2 m"),
    ],
)
def test_reset_options_outside_the_workspace_are_refused_naming_the_value(env_id, options, message):
    env = gym.make(env_id, backend="kinematic")
    with pytest.raises(ValueError, match=message):
        env.reset(seed=0, options=options)


@pytest.mark.parametrize("backend", BACKENDS)
def test_starts_on_the_workspace_edge_give_observations_inside_the_space(backend):
    env = gym.make("mobman/Reach3R-v0", backend=backend)
    for base_pose, goal in [((W, -W, 0.3), (-W, W)), ((-W, -W, -2.0), (W, W)), ((0.0, W, 3.0), (0.0, -W))]:
        observation, _ = env.reset(seed=0, options={"base_pose": base_pose, "goal": goal})
        assert env.observation_space.contains(observation)
    path = gym.make("mobman/PathFollow3R-v0", backend=backend)
    observation, _ = path.reset(seed=0, options={"path_origin": (W - 1.2, 1.2 - W), "path_angle": 0.7})
    assert path.observation_space.contains(observation)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("env_id", ["mobman/Reach3R-v0", "mobman/Reach3RGoal-v0", "mobman/PathFollow3R-v0"])
def test_a_platform_that_leaves_the_workspace_truncates_with_a_physics_error(env_id, backend):
    env = gym.make(env_id, backend=backend)
    observation, _ = env.reset(seed=0, options={"base_pose": (W - 0.02, 0.0, 0.0), "q": (0.0, 1.0, 1.0)})
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    action[0] = 1.0  # full speed along +x: 0.05 m per step
    observation, _, terminated, truncated, info = env.step(action)
    assert truncated and not terminated
    assert "left the workspace |x|, |y| <= 1000 m at p_m = (1000.03" in info["physics_error"]
    assert env.observation_space.contains(observation)
    assert info["base_pose"][0] <= W  # the last state inside
    with pytest.raises(ResetNeeded, match="truncated"):
        env.unwrapped.step(action)


def test_an_arm_without_limits_reports_a_clipped_margin_inside_the_space():
    free = RobotDescription(joints=(Joint("revolute", 0.5), Joint("revolute", 0.4)), q_star=(0.3, 0.8))
    env = MobileManipulatorEnv(robot=free, backend="kinematic")
    observation, info = env.reset(seed=0)
    assert info["joint_margin"] == math.inf
    assert observation[13 + 2] == pytest.approx(1e4) and env.observation_space.contains(observation)


@pytest.mark.parametrize("dt", [MIN_DT, 0.01, MAX_DT])
def test_dt_within_the_documented_range_is_accepted(dt):
    env = MobileManipulatorEnv(backend="kinematic", dt=dt)
    env.reset(seed=0)
    assert env.observation_space.contains(env.step(np.full(5, 0.5))[0])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(dt=1e6), r"^dt must lie in \[0.0001, 0.5\] s, got 1000000.0$"),
        (dict(dt=0.6), r"^dt must lie in \[0.0001, 0.5\] s, got 0.6$"),
        (dict(dt=1e-5), r"^dt must lie in \[0.0001, 0.5\] s, got 1e-05$"),
        (dict(robot=presets.paper_3r(link_length=40.0)), r"robot 'paper_3r' reaches up to 120 m from p_m"),
        (dict(stop_margin=200.0, robot="rpr"), r"robot 'rpr' reaches up to 201.6 m"),
        (dict(goal_distance=(1.0, 200.0)), r"^goal_distance must have r_max <= 100 m, got \[1.0, 200.0\]$"),
        (dict(task="path", path_speed=1e3), r"^path_speed must be <= 100 m/s, got 1000.0$"),
        (dict(task="path", start_offset=1e3), r"^start_offset must be <= 100 m, got 1000.0$"),
        (dict(task="path", path=[(0.0, 0.0), (500.0, 0.0)]), r"^path must stay within 100 m of its start"),
    ],
)
def test_arguments_beyond_the_documented_bounds_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        MobileManipulatorEnv(backend="kinematic", **kwargs)


def test_the_pymunk_backend_at_a_huge_dt_is_refused_rather_than_leaving_the_space():
    """dt=1e6 used to be accepted: every pymunk observation left the space and no physics_error said so."""
    with pytest.raises(ValueError, match="dt must lie in"):
        gym.make("mobman/Reach3R-v0", dt=1e6)
    env = gym.make("mobman/ReachRPR-v0", dt=MAX_DT)
    env.action_space.seed(0)
    env.reset(seed=0)
    for _ in range(100):
        observation, _, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(observation) or "physics_error" in info
        if terminated or truncated:
            env.reset()


def test_the_extent_bound_holds_the_presets_with_room():
    for factory in presets.PRESETS.values():
        robot = factory()
        assert robot.reach + abs(robot.axle_offset) + 0.1 * robot.n < EXTENT_BOUND / 10


# --------------------------------------------- item 3: integers beyond the float range are ValueErrors
@pytest.mark.parametrize(
    ("kwargs", "label"),
    [
        (dict(dt=HUGE), "dt"),
        (dict(success_tolerance=HUGE), "success_tolerance"),
        (dict(goal_distance=(1.0, HUGE)), "goal_distance"),
        (dict(goal_clearance=HUGE), "goal_clearance"),
        (dict(rho=-HUGE), "rho"),
        (dict(init_margin=HUGE), "init_margin"),
        (dict(stop_margin=HUGE), "stop_margin"),
        (dict(backend="pymunk", backend_options={"drive_force": HUGE}), "drive_force"),
        (dict(backend="pymunk", backend_options={"substeps": HUGE}), "substeps"),
        (dict(task="path", path_speed=HUGE), "path_speed"),
        (dict(task="path", path=[(0.0, 0.0), (HUGE, 1.0)]), "waypoints"),
        (dict(width=HUGE), "width"),
    ],
)
def test_huge_integer_arguments_raise_value_errors_naming_the_value(kwargs, label):
    kwargs.setdefault("backend", "kinematic")
    with pytest.raises(ValueError, match=rf"{label}.*1e\+400"):
        MobileManipulatorEnv(**kwargs)


@pytest.mark.parametrize(
    ("env_id", "options", "label"),
    [
        ("mobman/Reach3R-v0", {"base_pose": [HUGE, 0, 0]}, "base_pose"),
        ("mobman/Reach3R-v0", {"q": [0, HUGE, 0]}, "q"),
        ("mobman/Reach3R-v0", {"goal": (0, -HUGE)}, "goal"),
        ("mobman/PathFollow3R-v0", {"path_origin": [HUGE, 0]}, "path_origin"),
        ("mobman/PathFollow3R-v0", {"path_angle": HUGE}, "path_angle"),
    ],
)
def test_huge_integer_reset_options_raise_value_errors_naming_the_value(env_id, options, label):
    env = gym.make(env_id, backend="kinematic")
    with pytest.raises(ValueError, match=rf"reset option '{label}' must be (a )?finite( number)?, got .*1e\+400"):
        env.reset(seed=0, options=options)


@pytest.mark.parametrize("action", [[HUGE, 0, 0, 0, 0], np.array([0, 0, HUGE, 0, 0], dtype=object)])
def test_huge_integer_actions_raise_value_errors_and_leave_the_state(action):
    env = MobileManipulatorEnv(backend="kinematic")
    env.reset(seed=0)
    before = env.render_state()
    with pytest.raises(ValueError, match=r"^action must be (5 numbers|finite), got .*1e\+400"):
        env.step(action)
    assert env.render_state() == before
    env.step(np.zeros(5))


# ------------------------------------------------------------- item 4: no step after the episode ended
@pytest.mark.parametrize("env_id", ["mobman/Reach3R-v0", "mobman/Reach3RGoal-v0"])
def test_stepping_after_termination_raises_reset_needed(env_id):
    env = gym.make(env_id, backend="kinematic")
    robot = env.unwrapped.robot
    goal = robot.kinematics.end_effector(START["base_pose"], START["q"])
    env.reset(seed=0, options={**START, "goal": tuple(goal)})
    action = np.zeros(5, dtype=np.float32)
    _, _, terminated, _, _ = env.step(action)
    assert terminated
    for _ in range(2):  # it used to go on, with terminated back to False
        with pytest.raises(ResetNeeded, match=r"step\(\) needs reset\(\) first: the episode terminated \(success\)"):
            env.step(action)
    env.reset(seed=1)
    assert not env.step(action)[2]


def test_stepping_after_a_violation_termination_raises_reset_needed():
    env = MobileManipulatorEnv(backend="kinematic", terminate_on_violation=True, terminate_on_success=False)
    env.reset(options={**START, "q": (0.0, 2.0, 0.0), "goal": (3.0, 3.0)})
    action = np.array([0.0, 0.0, 0.0, 1.0, 0.0])  # q2 up to its stop, 0.1 outside F
    for _ in range(10):
        _, _, terminated, _, info = env.step(action)
        if terminated:
            break
    assert terminated and info["joint_margin"] < 0.0
    with pytest.raises(ResetNeeded, match="terminated"):
        env.step(action)


def test_stepping_before_the_first_reset_raises_reset_needed():
    env = MobileManipulatorEnv(backend="kinematic")
    with pytest.raises(ResetNeeded, match=r"reset\(\) has not been called"):
        env.step(np.zeros(5))
    with pytest.raises(ResetNeeded):
        MobileManipulatorEnv(backend="kinematic", render_mode="rgb_array").render()


def test_a_time_limit_truncation_is_the_wrapper_s_and_vector_envs_autoreset():
    env = gym.make("mobman/Reach3R-v0", backend="kinematic", max_episode_steps=3)
    env.reset(seed=0)
    for _ in range(3):
        *_, truncated, _ = env.step(np.zeros(5, dtype=np.float32))
    assert truncated
    vec = gym.make_vec("mobman/Reach3R-v0", num_envs=2, vectorization_mode="sync", backend="kinematic")
    goal = tuple(presets.paper_3r().kinematics.end_effector(START["base_pose"], START["q"]))
    vec.reset(seed=0, options={**START, "goal": goal})
    _, _, terminated, _, _ = vec.step(np.zeros((2, 5), dtype=np.float32))
    assert terminated.all()
    for _ in range(3):  # the next step resets the sub-envs rather than stepping them
        vec.step(np.zeros((2, 5), dtype=np.float32))
    vec.close()


# ------------------------------------------------------------- item 5: the spec's JSON round trip
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("env_id", ["mobman/Reach3R-v0", "mobman/Reach3RGoal-v0", "mobman/PathFollow3R-v0"])
def test_a_custom_robot_survives_the_spec_json_round_trip(env_id, backend):
    env = gym.make(env_id, robot=custom_robot(), backend=backend, goal_distance=(1.0, 2.0))
    rebuilt = gym.make(EnvSpec.from_json(env.spec.to_json()))
    assert rebuilt.unwrapped.robot == env.unwrapped.robot
    assert rebuilt.unwrapped.robot.name == "custom_tree" and rebuilt.unwrapped.backend == backend
    for item in (env, rebuilt):
        item.action_space.seed(5)
    first, second = env.reset(seed=4)[0], rebuilt.reset(seed=4)[0]
    for _ in range(20):
        flat = (lambda o: np.concatenate([o[k] for k in sorted(o)])) if isinstance(first, dict) else (lambda o: o)
        np.testing.assert_array_equal(flat(first), flat(second))
        first, second = env.step(env.action_space.sample())[0], rebuilt.step(rebuilt.action_space.sample())[0]


def test_the_robot_s_dict_form_is_accepted_as_robot():
    robot = custom_robot()
    env = gym.make("mobman/Reach3R-v0", robot=robot.to_dict(), backend="kinematic")
    assert env.unwrapped.robot == robot
    with pytest.raises(ValueError, match=r"joints\[1\] has unknown fields \['stroke'\]"):
        bad = robot.to_dict()
        bad["joints"][1]["stroke"] = 0.4
        gym.make("mobman/Reach3R-v0", robot=bad)


# ----------------------------------------------------------------- item 7: per-constraint costs
#: Per robot: (q, rho, epsilon) giving (cost_singularity, cost_joint_limit) = (0, 0), (0, 1), (1, 0), (1, 1).
COST_CASES = {
    "paper_3r": [
        ((0.0, 1.0, 1.0), 5.0, 0.1),  # ||J^dagger|| = 2.1, d(q, F^c) = 1.09
        ((0.0, 2.05, 0.5), 5.0, 0.1),  # d = 0.044
        ((0.0, 0.02, 0.02), 5.0, 0.1),  # stretched: ||J^dagger|| = 86, d = 2.07
        ((0.0, 0.02, 0.02), 5.0, 2.1),
    ],
    "rpr": [
        ((0.0, 0.25, 1.0), 1.2, 0.1),  # ||J^dagger|| = 1.14, d = 0.25
        ((0.0, 0.02, 0.01), 1.2, 0.1),  # d = 0.02
        ((0.0, 0.25, 1.5), 1.2, 0.1),  # ||J^dagger|| = 1.30
        ((0.0, 0.02, 1.0), 1.2, 0.1),  # ||J^dagger|| = 1.34, d = 0.02
    ],
    "dual_arm": [
        ((0.0, 1.0, 0.5, -1.0, -0.5), 5.0, 0.1),  # ||J^dagger|| = 2.1, d = 0.57
        ((0.0, 1.5, 0.5, -1.0, -0.5), 5.0, 0.1),  # d = 0.071
        ((0.0, 0.02, 0.02, -0.02, -0.02), 5.0, 0.1),  # ||J^dagger|| = 54, d = 1.55
        ((0.0, 0.02, 0.02, -0.02, -0.02), 5.0, 1.6),
    ],
}


@pytest.mark.parametrize("case", range(4))
@pytest.mark.parametrize("env_id", sorted(mobman.envs.ENV_IDS))
def test_each_constraint_has_its_cost_and_cost_is_their_union(env_id, case):
    costs = ((0.0, 0.0), (0.0, 1.0), (1.0, 0.0), (1.0, 1.0))[case]
    robot = gym.make(env_id).unwrapped.robot.name
    q, rho, epsilon = COST_CASES[robot][case]
    env = gym.make(env_id, backend="kinematic", rho=rho, epsilon=epsilon)
    options = {"base_pose": (0.0, 0.0, 0.0), "q": q}
    options.update({"path_origin": (3.0, 3.0), "path_angle": 0.0} if "Path" in env_id else {"goal": (3.0, 3.0)})
    _, info = env.reset(options=options)
    _, _, _, _, stepped = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    for item in (info, stepped):
        assert (item["cost_singularity"], item["cost_joint_limit"]) == costs
        assert item["cost"] == max(costs)


@pytest.mark.parametrize("env_id", sorted(mobman.envs.ENV_IDS))
def test_costs_match_their_thresholds_over_random_rollouts(env_id):
    rho = 1.2 if "RPR" in env_id else 3.0
    env = gym.make(env_id, backend="kinematic", rho=rho, epsilon=0.15)
    env.action_space.seed(0)
    _, info = env.reset(seed=0)
    seen = set()
    for _ in range(600):
        assert info["cost_singularity"] == float(info["jpinv_norm"] > rho)
        assert info["cost_joint_limit"] == float(info["joint_margin"] < 0.15)
        assert info["cost"] == max(info["cost_singularity"], info["cost_joint_limit"])
        seen.add((info["cost_singularity"], info["cost_joint_limit"]))
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        if terminated or truncated:
            _, info = env.reset()
    assert (0.0, 0.0) in seen and len(seen) >= 2


# ------------------------------------------------------------------------ item 8: the render size
@pytest.mark.parametrize("mode", ["rgb_array", "human"])
def test_width_and_height_set_the_image_size(mode):
    env = gym.make("mobman/ReachDualArm-v0", backend="kinematic", render_mode=mode, width=240, height=160)
    env.reset(seed=0)
    image = env.render()
    renderer = env.unwrapped._renderer
    assert (renderer.width, renderer.height) == (240, 160)
    if mode == "rgb_array":
        assert image.shape == (160, 240, 3)
    env.close()
    default = gym.make("mobman/Reach3R-v0", render_mode="rgb_array", backend="kinematic")
    default.reset(seed=0)
    assert default.render().shape == (400, 400, 3)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(width=0), r"^width must be an integer in \[64, 4096\], got 0$"),
        (dict(width=-200), r"^width must be an integer in \[64, 4096\], got -200$"),
        (dict(height=10), r"^height must be an integer in \[64, 4096\], got 10$"),
        (dict(height=5000), r"^height must be an integer in \[64, 4096\], got 5000$"),
        (dict(width=240.0), r"^width must be an integer, got 240.0$"),
        (dict(width=True), r"^width must be an integer, got True$"),
        (dict(height="160"), r"^height must be an integer, got '160'$"),
    ],
)
def test_bad_render_sizes_are_refused_at_construction(kwargs, message):
    with pytest.raises(ValueError, match=message):
        MobileManipulatorEnv(backend="kinematic", **kwargs)


def test_numpy_integers_are_render_sizes_and_the_goal_variant_takes_them():
    env = GoalConditionedMobileManipulatorEnv(backend="kinematic", render_mode="rgb_array", width=np.int64(96))
    env.reset(seed=0)
    assert env.render().shape == (400, 96, 3)
