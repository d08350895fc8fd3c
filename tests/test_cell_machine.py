"""The cell as a state machine: the states a run goes through, and aborts as return values, never as
exceptions through the backend's loop."""

import pytest

from hil.backend.sim import SimBackend
from hil.cell import CellRun, CellState
from hil.config import load_scenario
from hil.paths import scenarios_dir
from hil.runner import execute_run


@pytest.fixture
def watched(monkeypatch):
    """Every state the cell enters, and every exception that left the sample hook inside the backend."""
    states, escaped = [], []
    transition = CellRun.transition

    def recording_transition(self, state):
        following = transition(self, state)
        states.append(following)
        return following

    execute = SimBackend.execute

    def guarded_execute(self, phase, *, on_sample=None, **given):
        def hook(sample):
            try:
                on_sample(sample)
            except BaseException as exc:
                escaped.append(exc)
                raise

        return execute(self, phase, on_sample=None if on_sample is None else hook, **given)

    monkeypatch.setattr(CellRun, "transition", recording_transition)
    monkeypatch.setattr(SimBackend, "execute", guarded_execute)
    return states, escaped


def test_a_clean_run_goes_through_every_box_state_and_ends_done(watched):
    states, escaped = watched
    report = execute_run(load_scenario("smoke"), record=None)
    assert report.boxes_placed == 3 and not escaped
    assert states[-1] is CellState.DONE
    assert {CellState.WAITING_FOR_BOX, CellState.IMAGING, CellState.PICKING, CellState.CARRYING,
            CellState.PLACING, CellState.RETURNING} <= set(states)
    assert CellState.STOPPED not in states


def test_a_stop_decided_inside_the_sample_hook_is_a_return_value(watched):
    states, escaped = watched
    # The drift is found while box 1 is being placed: the camera trigger runs inside the sample hook.
    report = execute_run(load_scenario(scenarios_dir() / "faults" / "calibration_drift.toml"), record=None)
    assert [f.kind for f in report.faults] == ["calibration_drift"]
    assert not escaped
    assert states[-1] is CellState.STOPPED


def test_a_box_lost_on_the_way_sends_the_cell_re_homing(watched):
    states, escaped = watched
    report = execute_run(load_scenario(scenarios_dir() / "faults" / "suction_leak.toml"), record=None)
    assert [f.kind for f in report.faults] == ["suction_leak"] and not escaped
    assert CellState.REHOMING in states and states[-1] is CellState.DONE
