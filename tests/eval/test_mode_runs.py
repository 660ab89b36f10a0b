"""Mode runs: one per maximal stretch of a mode, a t run split where its reported transition changes."""

from mobman.eval.metrics import mode_runs


def test_a_transition_reported_outside_t_does_not_split_a_run():
    modes = ("e", "e", "e", "t", "t", "t", "m", "m")
    transitions = (None, ("e", "m"), None, ("e", "m"), ("e", "m"), ("m", "p"), None, ("m", "p"))
    assert mode_runs(modes, transitions) == [
        ("e", None, 0, 3),
        ("t", ("e", "m"), 3, 2),
        ("t", ("m", "p"), 5, 1),
        ("m", None, 6, 2),
    ]


def test_a_policy_without_modes_has_one_run_and_an_empty_episode_none():
    assert mode_runs((None,) * 4, (None,) * 4) == [(None, None, 0, 4)]
    assert mode_runs((), ()) == []
