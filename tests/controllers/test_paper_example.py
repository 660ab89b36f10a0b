"""The numerical example of Section V: what the reproduction matches of the paper's description."""

import numpy as np

import mobman.controllers as controllers
from tests.controllers.rollouts import make_env, run, visits


def test_section_v_example_reaches_out_repositions_and_repeats():
    env = make_env()
    robot = env.unwrapped.robot
    q_star = np.array(robot.q_star)
    f = robot.kinematics.forward(q_star, 0.0)
    start = {"base_pose": (2.0 - f[0], 2.0 - f[1], 0.0), "q": q_star, "goal": (0.0, 0.0)}
    policy = controllers.make("hybrid", env, **controllers.PAPER_EXAMPLE)
    assert policy.params.rho_prime == 4.0 and policy.params.rho == 5.0 and policy.params.platform_law == "none"
    record = run(policy, env, options=start)
    np.testing.assert_allclose(record.ee[0], (2.0, 2.0), atol=1e-12)
    runs = visits(record)
    # the arm reaches out in e until ||J^dagger|| reaches rho' = 4, then switches e -> t -> m
    assert runs[0][0] == "e" and runs[1][1] == ("e", "m")
    first_switch = runs[1][2]
    assert 3.7 <= record.jpinv[first_switch] <= 4.0
    # the platform repositions in m while the end effector holds still
    m_steps = [k for k, mode in enumerate(record.modes) if mode == "m"]
    platform_motion = np.linalg.norm(record.array("pose")[m_steps[-1], :2] - record.array("pose")[m_steps[0], :2])
    assert platform_motion > 0.3
    ee = record.array("ee")
    assert max(np.linalg.norm(ee[k + 1] - ee[k]) for k in m_steps) < 0.01
    # the reach-out / reposition cycle repeats, joint limits are never close, and the set-point is reached
    assert sum(1 for mode, *_ in runs if mode == "e") >= 3
    assert record.array("margin").min() > 0.4
    assert record.success


def test_searched_example_reproduces_the_papers_sequence():
    """Lengths, heading and Delta tau^t chosen by the recorded search give Fig. 8's e m p m e m p m e."""
    from mobman.eval.reproduce import SEARCHED, run_example

    run = run_example(SEARCHED)
    measured = {row["quantity"]: row["matches"] for row in run["comparison"]}
    assert run["measured"]["sequence"] == list("empmempme")
    assert abs(run["measured"]["first_switch_time"] - 1.2) <= 0.1
    assert run["measured"]["jpinv_at_first_switch"] >= 3.5
    assert run["measured"]["e_intervals"] == 3 and run["measured"]["p_intervals"] == 2
    assert run["measured"]["min_joint_margin"] >= 0.5 * run["measured"]["initial_joint_margin"]
    assert run["measured"]["success"]
    assert measured["intervals with sigma = p"] == "yes"
    assert measured["largest ||J†|| while sigma = m, and when"].startswith("not implied")
