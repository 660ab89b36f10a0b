"""Global convergence, a fast subset (the full 1,000-start study is `python -m mobman.controllers.convergence`)."""

import pytest

from mobman.controllers.convergence import main, study


@pytest.mark.parametrize(
    ("env_id", "starts"),
    [("mobman/Reach3R-v0", 120), ("mobman/ReachRPR-v0", 60), ("mobman/ReachDualArm-v0", 60)],
)
def test_designed_variant_reaches_the_set_point_from_random_starts_without_violations(env_id, starts):
    result = study(env_id, "hybrid", starts, seed=10_000)
    assert result.successes == starts
    assert result.margin_violations == 0
    assert result.jpinv_violations == 0
    assert max(result.times) <= 30.0  # the time limit of the registered ids


def test_paper_variant_is_measurably_worse_on_the_same_starts():
    designed = study("mobman/Reach3R-v0", "hybrid", 40, seed=20_000)
    paper = study("mobman/Reach3R-v0", "hybrid-paper", 40, seed=20_000)
    assert paper.successes < designed.successes


def test_cli_refuses_bad_arguments(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--starts", "0"])
    assert exit_info.value.code == 2
    assert "--starts: must be a positive integer, got '0'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--controller", "mpc"])


def test_cli_prints_a_table_row_per_study(capsys):
    assert main(["--env", "mobman/Reach3R-v0", "--controller", "hybrid", "--starts", "3"]) == 0
    out = capsys.readouterr().out
    assert "| mobman/Reach3R-v0 | kinematic | hybrid | 3/3" in out


def test_paper_variant_failures_are_classified_as_m_p_cycling_or_stuck_in_p():
    result = study("mobman/Reach3R-v0", "hybrid-paper", 40, seed=20_000)
    failures = result.starts - result.successes
    assert failures > 0 and result.cycling_failures + result.stuck_in_p_failures == failures
    assert result.cycling_failures > result.stuck_in_p_failures > 0
