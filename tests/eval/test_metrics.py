import math

import numpy as np
import pytest

from mobman.eval.metrics import MetricContext, episode_metrics, metric_names
from tests.eval.sequences import records_from_sequences

CONTEXT = MetricContext(
    dt=0.5, rho=5.0, epsilon=0.1, input_bounds=(1.0, 2.0, 2.0), success_tolerance=0.05, time_limit=10.0
)


def straight_episode(**extra):
    # end effector moves 1 m per step along x toward a set-point 3 m away
    ee = [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (3.0, 0.0)]
    distance = [3.0, 2.0, 1.0, 0.0]
    actions = [(0.0, 0.0, 0.5), (0.0, 0.0, 1.0), (0.0, 0.5, 2.0)]
    return records_from_sequences(distance, ee, actions, CONTEXT.dt, **extra)


def test_task_metrics_of_a_straight_approach():
    m = episode_metrics(straight_episode(), CONTEXT)
    assert m["success"] == 1.0 and m["time_to_goal"] == 1.5
    assert m["final_error"] == 0.0 and m["initial_distance"] == 3.0
    assert m["path_ratio"] == pytest.approx(1.0)


def test_detour_raises_path_ratio_and_failure_has_no_time_to_goal():
    ee = [(0.0, 0.0), (0.0, 1.0), (1.0, 1.0)]
    record = records_from_sequences([2.0, math.hypot(2, 1), 1.0], ee, [(0, 0, 0), (0, 0, 0)], CONTEXT.dt)
    m = episode_metrics(record, CONTEXT)
    assert m["success"] == 0.0 and math.isnan(m["time_to_goal"])
    assert m["path_ratio"] == pytest.approx(2.0)


def test_singularity_and_constraint_shares_count_the_states_after_each_step():
    record = straight_episode(
        jpinv_norm=[1.0, 6.0, 7.0, 2.0], joint_margin=[0.5, 0.05, -0.01, 0.3], cost=[1.0, 1.0, 1.0, 0.0]
    )
    m = episode_metrics(record, CONTEXT)
    assert m["max_jpinv"] == 7.0 and m["share_jpinv_above_rho"] == pytest.approx(2 / 3)
    assert m["min_margin"] == -0.01
    assert m["share_margin_below_epsilon"] == pytest.approx(2 / 3)
    assert m["share_margin_negative"] == pytest.approx(1 / 3)
    assert m["cost"] == 2.0  # the reset state's cost is not a step


def test_task_space_maximum_ignores_states_reached_only_in_joint_space_modes():
    record = straight_episode(
        jpinv_norm=[1.0, 2.0, 9.0, 3.0],
        modes=["e", "m", "m"],
        task_space=[True, False, False],
        transitions=[None, None, None],
    )
    m = episode_metrics(record, CONTEXT)
    assert m["max_jpinv"] == 9.0 and m["max_jpinv_task_space"] == 2.0


def test_control_metrics_use_the_applied_input_and_its_bounds():
    record = records_from_sequences(
        [3, 2, 1, 0.5], [(0, 0)] * 4, [(0.0, 0.0, 0.5), (0.0, 0.0, 1.5), (0.0, 0.5, -1.0)], CONTEXT.dt
    )
    m = episode_metrics(record, CONTEXT)
    assert m["max_u_ratio_q1"] == 1.0 and m["max_u_ratio_omega"] == 0.5 and m["max_u_ratio_v"] == 0.0
    assert m["saturation_share"] == pytest.approx(1 / 3)
    # applied q1: 0.5, 1.0 (clipped), -1.0 in units of the bound 2 rad/s; steps of dt = 0.5 s
    assert m["max_du_dt_q1"] == pytest.approx(2.0 * 2.0 / 0.5)
    assert m["lipschitz"] == pytest.approx(2.0 / 0.5)
    assert m["total_variation"] == pytest.approx(0.5 + 2.0 + 0.5)


def test_mode_metrics_count_intervals_switches_and_illegal_switches():
    modes = ["e", "e", "t", "t", "m", "t", "p", "t", "e"]
    transitions = [None, None, ("e", "m"), ("e", "m"), None, ("m", "p"), None, ("p", "e"), None]
    n = len(modes)
    record = records_from_sequences(
        [1.0] * (n + 1),
        [(0, 0)] * (n + 1),
        [(0, 0, 0)] * n,
        CONTEXT.dt,
        modes=modes,
        transitions=transitions,
        task_space=[m == "e" for m in modes],
    )
    m = episode_metrics(record, CONTEXT)
    assert m["time_in_e"] == 1.5 and m["time_in_t"] == 2.0 and m["time_in_m"] == 0.5
    assert m["intervals_e"] == 2 and m["intervals_p"] == 1
    assert m["switches"] == 6
    assert m["illegal_switches"] == 1  # entering t(p, e): p -> t -> e is not an allowed sequence


def test_direct_switch_and_zero_dwell_transition():
    def illegal(modes, transitions):
        n = len(modes)
        record = records_from_sequences(
            [1.0] * (n + 1), [(0, 0)] * (n + 1), [(0, 0, 0)] * n, CONTEXT.dt, modes=modes, transitions=transitions
        )
        return episode_metrics(record, CONTEXT)["illegal_switches"]

    assert illegal(["e", "m"], [None, None]) == 1
    assert illegal(["e", "t", "t", "p"], [None, ("e", "m"), ("m", "p"), None]) == 0
    assert illegal(["e", "t", "t", "p"], [None, ("e", "m"), ("e", "p"), None]) >= 1


def test_policy_without_modes_has_undefined_mode_metrics_and_full_task_space():
    m = episode_metrics(straight_episode(jpinv_norm=[1.0, 2.0, 3.0, 4.0]), CONTEXT)
    assert math.isnan(m["switches"]) and math.isnan(m["time_in_e"])
    assert m["max_jpinv_task_space"] == 4.0
    assert list(m) == list(metric_names(CONTEXT))


def test_context_refuses_bad_values():
    with pytest.raises(ValueError, match="dt"):
        MetricContext(dt=0.0, rho=5.0, epsilon=0.1, input_bounds=(1, 1, 1), success_tolerance=0.05, time_limit=1)
    with pytest.raises(ValueError, match="input_bounds"):
        MetricContext(dt=0.1, rho=5.0, epsilon=0.1, input_bounds=(1, -1, 1), success_tolerance=0.05, time_limit=1)
    with pytest.raises(ValueError, match="MetricContext.path_following must be True or False, got 'yes'"):
        MetricContext(
            dt=0.1,
            rho=5.0,
            epsilon=0.1,
            input_bounds=(1, 1, 1),
            success_tolerance=0.05,
            time_limit=1,
            path_following="yes",
        )
    with pytest.raises(ValueError, match="channels"):
        episode_metrics(records_from_sequences([1, 1], [(0, 0)] * 2, [(0, 0)], 0.5), CONTEXT)
    assert np.isfinite(episode_metrics(straight_episode(), CONTEXT)["us_per_action"])


PATH_CONTEXT = MetricContext(
    dt=0.5,
    rho=5.0,
    epsilon=0.1,
    input_bounds=(1.0, 2.0, 2.0),
    success_tolerance=0.05,
    time_limit=10.0,
    path_following=True,
)


def path_episode(path_rate, path_progress, distance, rate_action=1.0):
    steps = len(distance) - 1
    return records_from_sequences(
        distance,
        [(0.0, 0.0)] * (steps + 1),
        [(0.0, 0.0, 0.5, rate_action)] * steps,
        PATH_CONTEXT.dt,
        path_progress=path_progress,
        path_rate=path_rate,
        is_success=[p >= 1.0 and d < PATH_CONTEXT.success_tolerance for p, d in zip(path_progress, distance)],
    )


def test_path_metrics_of_a_record_with_held_and_advancing_steps():
    # steps 1 and 4 advance; 2 and 3 hold; step 5 has rate 1 but the path had already ended
    record = path_episode(
        path_rate=[0.0, 1.0, 0.0, 0.0, 1.0, 1.0],
        path_progress=[0.0, 0.4, 0.4, 0.4, 1.0, 1.0],
        distance=[0.2, 0.1, 0.3, 0.4, 0.2, 0.01],
    )
    m = episode_metrics(record, PATH_CONTEXT)
    assert m["rms_tracking_error"] == pytest.approx(math.sqrt((0.1**2 + 0.2**2) / 2))
    assert m["max_tracking_error"] == pytest.approx(0.2)  # 0.3 and 0.4 were reached while held
    assert m["share_path_held"] == pytest.approx(2 / 5)
    assert m["time_to_complete"] == 2.0  # the end of the path at s_4; within tolerance only at s_5
    assert m["success"] == 1.0 and m["time_to_goal"] == 2.5
    assert m["final_path_progress"] == 1.0
    assert list(m) == list(metric_names(PATH_CONTEXT))


def test_an_unfinished_path_that_never_advances_has_undefined_tracking_and_completion():
    record = path_episode(path_rate=[0.0] * 4, path_progress=[0.0] * 4, distance=[0.3, 0.2, 0.1, 0.05])
    m = episode_metrics(record, PATH_CONTEXT)
    assert math.isnan(m["rms_tracking_error"]) and math.isnan(m["max_tracking_error"])
    assert m["share_path_held"] == 1.0 and math.isnan(m["time_to_complete"])
    assert m["success"] == 0.0 and m["final_path_progress"] == 0.0


def test_the_path_rate_channel_is_not_a_robot_input_in_the_control_metrics():
    record = path_episode(path_rate=[0.0, 1.0, 1.0], path_progress=[0.0, 0.1, 0.2], distance=[0.1] * 3, rate_action=1.5)
    m = episode_metrics(record, PATH_CONTEXT)
    assert m["saturation_share"] == 0.0 and m["max_u_ratio"] == 0.5
    assert [c for c in PATH_CONTEXT.channels] == ["v", "omega", "q1"]


def test_path_and_reach_records_are_refused_by_the_other_context():
    path = path_episode(path_rate=[0.0, 1.0], path_progress=[0.0, 0.1], distance=[0.1, 0.1])
    with pytest.raises(ValueError, match="carries path-following series"):
        episode_metrics(path, CONTEXT)
    with pytest.raises(ValueError, match="carries no path-following series"):
        episode_metrics(straight_episode(), PATH_CONTEXT)
    assert "rms_tracking_error" not in metric_names(CONTEXT)


def test_hold_drift_is_the_largest_displacement_within_one_m_or_p_interval():
    # two m intervals (steps 1-2 and 6) and one p interval (steps 4); e and t steps in between move freely
    modes = ["e", "m", "m", "t", "p", "t", "m"]
    ee = [(0, 0), (1, 0), (1.1, 0), (1.0, 0.3), (2, 0), (2, 0.05), (3, 0), (3.2, 0)]
    record = records_from_sequences(
        [1.0] * 8, ee, [(0, 0, 0)] * 7, CONTEXT.dt, modes=modes, transitions=[None] * 7, task_space=[True] * 7
    )
    m = episode_metrics(record, CONTEXT)
    # first m interval: from (1, 0) through (1.1, 0) to (1.0, 0.3), the state after its last step
    assert m["max_hold_drift_m"] == pytest.approx(0.3)
    assert m["max_hold_drift_p"] == pytest.approx(0.05)
    assert list(m) == list(metric_names(CONTEXT))


def test_hold_drift_is_undefined_without_modes_or_for_a_mode_never_visited():
    m = episode_metrics(straight_episode(), CONTEXT)
    assert math.isnan(m["max_hold_drift_m"]) and math.isnan(m["max_hold_drift_p"])
    only_e_and_m = straight_episode(modes=["e", "m", "m"], transitions=[None] * 3)
    m = episode_metrics(only_e_and_m, CONTEXT)
    assert m["max_hold_drift_m"] == pytest.approx(2.0)  # m from s_1 = (1, 0) up to s_3 = (3, 0)
    assert math.isnan(m["max_hold_drift_p"])


def test_max_action_change_is_the_largest_step_of_any_component_before_clipping():
    actions = [(0.0, 0.0, 0.5), (0.2, -0.4, 1.5), (0.2, 0.3, 1.4)]
    record = records_from_sequences([3, 2, 1, 0.5], [(0, 0)] * 4, actions, CONTEXT.dt)
    m = episode_metrics(record, CONTEXT)
    assert m["max_action_change"] == pytest.approx(1.0)  # q1: 0.5 -> 1.5, although both clip below 1 -> 1
    single = records_from_sequences([3, 2], [(0, 0)] * 2, [(0.3, 0.0, 0.5)], CONTEXT.dt)
    assert episode_metrics(single, CONTEXT)["max_action_change"] == 0.0
    empty = records_from_sequences([3], [(0, 0)], np.zeros((0, 3)), CONTEXT.dt)
    assert math.isnan(episode_metrics(empty, CONTEXT)["max_action_change"])


def test_max_action_change_counts_the_path_rate_channel():
    record = path_episode(path_rate=[0.0, 1.0, 1.0], path_progress=[0.0, 0.1, 0.2], distance=[0.1] * 3)
    assert episode_metrics(record, PATH_CONTEXT)["max_action_change"] == 0.0
    steps = records_from_sequences(
        [0.1] * 3,
        [(0.0, 0.0)] * 3,
        [(0.0, 0.0, 0.5, 0.0), (0.0, 0.0, 0.5, 0.8)],
        PATH_CONTEXT.dt,
        path_progress=[0.0, 0.0, 0.1],
        path_rate=[0.0, 0.0, 0.8],
    )
    assert episode_metrics(steps, PATH_CONTEXT)["max_action_change"] == pytest.approx(0.8)
