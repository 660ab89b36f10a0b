"""A batch's column-wise recorder builds the records a single env's recorder builds from the same infos."""

import dataclasses

import numpy as np
import pytest

from mobman.eval.records import BatchRecorder, EpisodeRecorder

MODES = ("e", "t", "m", "m", "t", "e")


def state_info(row, k, path=False, error=None):
    """A single env's ``info`` of state ``k`` of an episode in row ``row`` (made-up values)."""
    info = {
        "time": 0.05 * k,
        "distance": 2.0 / (1 + k + row),
        "jpinv_norm": 1.0 + 0.1 * k * (row + 1),
        "joint_margin": 0.5 - 0.01 * k,
        "cost": float(k % 3 == 0),
        "is_success": k >= 4,
        "ee_pos": np.array([0.1 * k, -0.2 * row]),
        "base_pose": np.array([row, k, 0.3]),
        "q": np.array([0.1, 0.2, 0.3]) * (k + 1),
    }
    if path:
        info["path_progress"], info["path_rate"] = min(1.0, 0.2 * k), 0.0 if k == 0 else 0.5
    if error is not None:
        info["physics_error"] = error
    return info


def description(k):
    mode = MODES[k % len(MODES)]
    return {"mode": mode, "task_space": mode == "e", "transition": ("e", "m") if mode == "t" else None}


def batched(infos, rows=None, num_rows=3):
    """The batched ``info`` of ``num_rows`` rows, ``infos`` at ``rows`` (``None``: all), others made up.

    ``physics_error`` comes with its mask, as the vector env gives it.
    """
    if rows is not None:
        by_row = dict(zip(rows, infos))
        infos = [by_row.get(row, state_info(row, 99, "path_rate" in infos[0])) for row in range(num_rows)]
    out = {key: np.array([info[key] for info in infos]) for key in infos[0] if key != "physics_error"}
    errors = [info.get("physics_error") for info in infos]
    if any(error is not None for error in errors):
        out["physics_error"] = np.array(errors, dtype=object)
        out["_physics_error"] = np.array([error is not None for error in errors])
    return out


def assert_records_equal(a, b):
    for field in dataclasses.fields(a):
        left, right = getattr(a, field.name), getattr(b, field.name)
        if isinstance(left, np.ndarray):
            assert left.dtype == right.dtype and left.shape == right.shape, field.name
            np.testing.assert_array_equal(left, right, err_msg=field.name)
        else:
            assert left == right, field.name


@pytest.mark.parametrize("path", [False, True])
@pytest.mark.parametrize("trace", [False, True])
def test_batch_rows_give_the_records_of_a_single_env(path, trace):
    lengths = {0: 7, 1: 3, 2: 5}  # steps per episode: row 0 outgrows the columns, row 1 starts again
    batch = BatchRecorder(3, trace=trace, capacity=2)
    singles = {row: EpisodeRecorder(trace=trace) for row in lengths}
    expected, got = [], []
    batch.observe_rows(batched([state_info(row, 0, path) for row in range(3)]))
    for single_row, single in singles.items():
        single.observe(state_info(single_row, 0, path))
    step = {row: 0 for row in lengths}
    episodes = {row: 0 for row in lengths}
    while singles:
        rows = sorted(singles)
        actions = np.array([[0.1 * step[row], -0.5, 1.5, 0.0, row] for row in rows], dtype=np.float32)
        batch.act_rows(rows, actions, [description(step[row]) for row in rows], 250.0)
        for row, action in zip(rows, actions):
            singles[row].act(action, description(step[row]), 250.0)
            step[row] += 1
        batch.observe_rows(batched([state_info(row, step[row], path) for row in rows], rows), rows)
        for row in rows:
            singles[row].observe(state_info(row, step[row], path))
            if step[row] == lengths[row]:
                expected.append(singles.pop(row).finish(True, False))
                got.append(batch.finish_row(row, True, False))
                episodes[row] += 1
                if row == 1 and episodes[row] < 2:  # the row takes a second episode
                    singles[row], step[row] = EpisodeRecorder(trace=trace), 0
                    singles[row].observe(state_info(row, 0, path))
                    batch.observe_rows(batched([state_info(row, 0, path)], [row]), [row])
    assert len(got) == 4
    for a, b in zip(got, expected):
        assert_records_equal(a, b)
    assert got[0].steps == 3 and got[-1].steps == 7
    assert (got[0].path_rate is not None) == path and (got[0].q is not None) == trace


def test_a_physics_error_counts_only_in_the_last_state():
    recorder = BatchRecorder(3)
    recorder.observe_rows(batched([state_info(0, 0), state_info(1, 0, error="blew up early"), state_info(2, 0)]))
    recorder.act_rows([0, 1], np.zeros((2, 5), dtype=np.float32), None, 1.0)
    # row 2 is not recorded at this step: its error is not its episode's
    infos = [state_info(0, 1, error="blew up"), state_info(1, 1), state_info(2, 1, error="idle row")]
    recorder.observe_rows(batched(infos), [0, 1])
    assert recorder.finish_row(0, False, True).physics_error == "blew up"
    assert recorder.finish_row(1, False, True).physics_error is None
    single = EpisodeRecorder()
    single.observe(state_info(0, 0))
    single.act(np.zeros(5), None, 1.0)
    single.observe(state_info(0, 1, error="blew up"))
    record = single.finish(False, True)
    assert record.physics_error == "blew up" and record.modes == (None,) and record.task_space.tolist() == [True]


def test_a_row_with_unmatched_states_and_actions_is_refused():
    recorder = BatchRecorder(3)
    recorder.observe_rows(batched([state_info(row, 0) for row in range(3)]))
    recorder.act_rows([0], np.zeros((1, 5)), None, 1.0)
    with pytest.raises(ValueError, match="one more state than actions"):
        recorder.finish_row(0, True, False)


def test_an_unknown_mode_is_refused():
    recorder = EpisodeRecorder()
    recorder.observe(state_info(0, 0))
    recorder.act(np.zeros(5), {"mode": "x"}, 1.0)
    recorder.observe(state_info(0, 1))
    with pytest.raises(ValueError, match="policy reported modes"):
        recorder.finish(True, False)


@pytest.mark.parametrize("rows", [0, -1, True, 2.5])
def test_a_bad_row_count_is_refused(rows):
    with pytest.raises(ValueError, match="num_rows must be a positive integer"):
        BatchRecorder(rows)


def test_mode_reports_are_read_as_the_policy_gave_them_whatever_their_types():
    recorder = BatchRecorder(3)
    recorder.observe_rows(batched([state_info(row, 0) for row in range(3)]))
    descriptions = [
        {"mode": "t", "task_space": 1, "transition": ["e", "m"]},  # unhashable: read through mode_report
        {"mode": "m"},  # no task_space: task-space control; no transition
        None,
    ]
    recorder.act_rows(None, np.zeros((3, 5)), descriptions, 1.0)
    recorder.observe_rows(batched([state_info(row, 1) for row in range(3)]))
    records = [recorder.finish_row(row, True, False) for row in range(3)]
    assert [r.modes for r in records] == [("t",), ("m",), (None,)]
    assert [r.transitions for r in records] == [(("e", "m"),), (None,), (None,)]
    assert [r.task_space.tolist() for r in records] == [[True], [True], [True]]
