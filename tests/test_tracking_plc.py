"""Conveyor tracking through the PLC mailbox: the embedded emulator counts the twin's belt encoder, and each
meeting starts on the PLC's own encoder count."""

import time

from hil.cell.tracking import TrackingCellRun
from hil.config import load_scenario
from hil.planning.tracking import TrackingPlanner
from hil.stress import cpu_burners, spin

BOXES = "3"
# Half the 2 mm budget: the twin replays the PLC's counters to a tenth of that (a quarter of a millimetre idle or
# under CPU burners), so a replay or timing fault of a few milliseconds at belt speed shows.
PICK_ERROR_MM = 1.0


def _picked_moving(data):
    assert (data["backend"], data["pick"]) == ("plc", "tracking")
    assert data["boxes_placed"] == 3 and data["stack_valid"] and data["faults"] == []
    assert data["pick_error_mm"]["max"] <= PICK_ERROR_MM
    assert data["vision_error_mm"]["x"]["max"] <= 1.0 and data["vision_error_mm"]["y"]["max"] <= 1.0
    assert 148.5 <= data["belt_speed_at_pick_mm_s"]["min"] <= data["belt_speed_at_pick_mm_s"]["max"] <= 151.5


def test_tracking_on_the_embedded_emulator_picks_every_box_moving(hil, monkeypatch):
    """At the simulation's pace: the next meeting is planned while a box is carried and its lift off the stack is
    queued behind the release, so the arm never waits at the stack (the cycle is the PLC's real time: 1.54-1.57 s
    measured, as in the simulation; with the lift handed over once the PLC stood at rest, 0.1 s more a box). Box
    2's planning is stalled 0.15 s (ten times what it takes here), and still done long before box 1 comes down:
    planned as the arm came down, 21 ms were left for it and the box was planned again with the arm down."""
    calls = _stall_the_first_plan_from_the_stack(monkeypatch, 0.15)
    result = hil("run", "tracking", "--boxes", BOXES, "--backend", "plc", "--no-record", json=True)
    assert result.code == 0, result.data["faults"]
    _picked_moving(result.data)
    assert result.data["cycle_time_s"]["mean"] <= 1.6
    assert calls[0] == 2 and calls.count(2) == 1  # box 2 planned once, from the lift off the stack


def test_the_pick_on_the_embedded_emulator_holds_its_budget_under_cpu_burners(hil):
    """The meeting starts on the PLC's encoder count, not when the PC's command happens to arrive, and the
    twin dates the PLC's readings by the belt count of their scan: a busy PC moves neither the pick nor the
    stack."""
    with cpu_burners():
        result = hil("run", "tracking", "--boxes", BOXES, "--backend", "plc", "--no-record", json=True)
    assert result.code == 0, result.data["faults"]
    _picked_moving(result.data)


# Longer than the whole start lead (`cell.tracking.START_LEAD_S`, 0.3 s).
MEETING_STALL_S = 0.5


def _stall_the_first_plan_from_the_stack(monkeypatch, stall_s: float) -> list:
    """Stall the first meeting planned from the lift off the stack for the PLC by `stall_s`; the pallet slots of the
    calls made (its planner stops after each place; the dry run in simulation before it does not)."""
    plan_tracked, calls = TrackingPlanner.plan_tracked, []

    def stalled_from_the_stack(self, slot, *args, from_rest: bool, **kwargs):
        if not from_rest and self.rest_after_place:
            calls.append(slot)
            if len(calls) == 1:
                spin(stall_s)
        return plan_tracked(self, slot, *args, from_rest=from_rest, **kwargs)

    monkeypatch.setattr(TrackingPlanner, "plan_tracked", stalled_from_the_stack)
    return calls


def _with_the_arm_down(monkeypatch):
    """Have the cell plan each meeting from the stack only once the arm is down (`_lift_into_meeting`), not while the
    box before is carried."""
    monkeypatch.setattr(TrackingCellRun, "_plan_from_the_stack", lambda self: None)


def test_a_meeting_planned_too_late_for_its_start_count_is_written_off_and_the_run_goes_on(hil, monkeypatch):
    """A PC that stalls while it plans the meeting of box 2 (planned from the lift off box 1's slot, the arm
    down) cannot hand it over before its belt count: started late, it would come down where the box was. The
    box is written off and box 3 is picked; before, the late meeting found no box to seal on and stopped the
    run."""
    _with_the_arm_down(monkeypatch)
    _stall_the_first_plan_from_the_stack(monkeypatch, MEETING_STALL_S)
    result = hil("run", "tracking", "--boxes", BOXES, "--backend", "plc", "--no-record", json=True)
    faults = result.data["faults"]
    assert [(f["box"], f["kind"], f["recovery"]) for f in faults] == [(2, "box_missed", "skip")], faults
    assert "start lead" in faults[0]["detail"]
    assert result.data["boxes_placed"] == 2 and result.data["stack_valid"]
    assert result.data["pick_error_mm"]["max"] <= PICK_ERROR_MM


def test_a_meeting_that_reaches_the_plc_after_its_start_count_is_stopped_before_it_comes_down(hil, monkeypatch):
    """Planned in time but handed over late (here: a stall right after the check, standing for a slow valve
    command or download), the lift off box 1's slot into box 2's meeting starts on the PLC after its count.
    The backend sees that from the count the PLC latched at the start and stops the arm as it leaves the stack;
    before, the meeting ran on and came down behind box 2 (no seal)."""
    _with_the_arm_down(monkeypatch)
    in_time, calls = TrackingCellRun._in_time, []

    def stalled_after(self, *args, **kwargs):
        calls.append(None)
        on_time = in_time(self, *args, **kwargs)
        if len(calls) == 2:  # box 2, planned from the lift off box 1's slot
            spin(MEETING_STALL_S)
        return on_time

    monkeypatch.setattr(TrackingCellRun, "_in_time", stalled_after)
    _stopped_as_it_leaves_the_stack(hil("run", "tracking", "--boxes", BOXES, "--backend", "plc", "--no-record",
                                        json=True))


def _stopped_as_it_leaves_the_stack(result) -> None:
    """Box 1 placed, and the run stopped because the lift off its slot started on the PLC after its count."""
    faults = result.data["faults"]
    assert result.code != 0
    assert [(f["box"], f["kind"], f["recovery"]) for f in faults] == [(1, "motion_fault", "stop")], faults
    assert faults[0]["detail"].startswith("lift_place: started") and "after its start count" in faults[0]["detail"]
    assert result.data["boxes_placed"] == 1 and result.data["stack_valid"]


# Longer than a meeting planned while the box before is carried may take: it is planned as the box is seen, about
# half a second before the arm comes down on the stack, and must be handed over by the release's start and 20 ms.
EARLY_STALL_S = 0.8


def test_a_meeting_planned_too_slowly_before_the_descent_is_planned_again_with_the_arm_down(hil, monkeypatch):
    """Box 2's meeting, planned while box 1 is carried, takes so long that the lift off the stack could no longer be
    handed over behind the release: the cell hands nothing over and plans the box again once
    the arm is down (a lift handed over late would have been stopped on the PLC, and the run with it). Whether
    box 2 still fits the window then depends on how busy the PC is, and box 3, fed on the belt's pitch whatever
    the arm does, comes that much later into the arm's cycle: each may be written off, nothing else goes wrong."""
    calls = _stall_the_first_plan_from_the_stack(monkeypatch, EARLY_STALL_S)
    result = hil("run", "tracking", "--boxes", BOXES, "--backend", "plc", "--no-record", json=True)
    faults = result.data["faults"]
    assert all((f["box"], f["kind"], f["recovery"]) in ((2, "box_missed", "skip"), (3, "box_missed", "skip"))
               for f in faults), faults
    assert result.data["boxes_placed"] == 3 - len(faults) and result.data["stack_valid"]
    assert calls[:2] == [2, 2]  # box 2 twice: while box 1 is carried, then with the arm down
    assert result.data["pick_error_mm"]["max"] <= PICK_ERROR_MM


def test_a_meeting_handed_over_late_from_before_the_descent_is_stopped_before_it_comes_down(hil, monkeypatch):
    """Planned before the descent and in time, but handed over after a stall: the lift off box 1's slot starts on
    the PLC after its count, and the backend stops the arm as it leaves the stack (see the test above for the
    meeting planned with the arm down)."""
    hand_over, calls = TrackingCellRun._hand_over, []

    def stalled_first(self, *args, **kwargs):
        calls.append(None)
        if len(calls) == 1:
            spin(MEETING_STALL_S)
        return hand_over(self, *args, **kwargs)

    monkeypatch.setattr(TrackingCellRun, "_hand_over", stalled_first)
    _stopped_as_it_leaves_the_stack(hil("run", "tracking", "--boxes", BOXES, "--backend", "plc", "--no-record",
                                        json=True))


def test_a_trigger_edge_the_sample_hook_missed_is_imaged_at_the_edge_and_met_from_the_stack(hil, monkeypatch,
                                                                                             tmp_path):
    """The PC takes a phase's readings in batches and replays each batch on the twin after its sample hook has
    run, so a trigger edge late in a phase is on the twin before the cell has looked at it. Here the cell's
    sample hook looks at nothing of the trigger while box 1 is carried down to the stack. The twin took box 2's
    frame at the edge, and the cell looks once more when the arm is down, so box 2 is imaged where the beam put
    it and met from the lift off the stack. Without the frame at the edge, box 2 was imaged 35 mm on, outside
    the frame's gate (`vision_no_box`); without the look at the place, it was met only after a lift to rest,
    too late for the window (`box_missed`, its lift off the belt ending at 399 mm). The trigger, the camera and the
    feeder stand 50 mm downstream of the bundled ones, so box 2 breaks the beam late in box 1's transfer and is
    still in it when the arm is down (the bundled trigger sees it early in the transfer: blind that long, the
    cell would miss the box's whole passage through the beam)."""
    late_edge = tmp_path / "late_edge.toml"
    late_edge.write_text(f'extends = "{load_scenario("tracking").source}"\nname = "tracking-late-edge"\n'
                         "[conveyor.tracking]\ntrigger_x_mm = 660.0\n[conveyor.feeder]\nspawn_distance_mm = 300.0\n"
                         "[camera]\nposition_mm = [725.0, 200.0, 450.0]\n", encoding="utf-8")
    on_sample, watch_trigger, blind = TrackingCellRun._on_sample, TrackingCellRun._watch_trigger, [False]

    def sample_hook(self, sample):
        phase = self._phase
        blind[0] = self.backend.real_time and phase.box == 1 and phase.name in ("transfer", "descend_place")
        try:
            on_sample(self, sample)
        finally:
            blind[0] = False

    def watched_unless_blind(self):
        if not blind[0]:
            watch_trigger(self)

    monkeypatch.setattr(TrackingCellRun, "_on_sample", sample_hook)
    monkeypatch.setattr(TrackingCellRun, "_watch_trigger", watched_unless_blind)
    result = hil("run", str(late_edge), "--boxes", BOXES, "--backend", "plc", "--no-record", json=True)
    assert result.code == 0, result.data["faults"]
    _picked_moving(result.data)


def _stall_once_as_box_1_is_carried(monkeypatch, stall_s: float) -> None:
    """Freeze the cell for `stall_s` at box 1's first transfer sample on the PLC: the bundled trigger sees box 2 early
    in that transfer, so its whole passage through the beam (a box length at belt speed, 0.33 s) falls into the
    stall, and the twin replays it in one batch after the cell looked."""
    on_sample, stalled = TrackingCellRun._on_sample, []

    def stalled_once(self, sample):
        phase = self._phase
        if not stalled and self.backend.real_time and phase.box == 1 and phase.name == "transfer":
            stalled.append(phase)
            time.sleep(stall_s)
        on_sample(self, sample)

    monkeypatch.setattr(TrackingCellRun, "_on_sample", stalled_once)


def test_a_box_that_passes_the_trigger_while_the_cell_is_frozen_is_imaged_from_the_edge_count_and_picked(
        hil, monkeypatch):
    """The cell counts the trigger beam's edges (`CellIO.beam_breaks`, counted on every physics step of the twin) and
    does not sample its level: frozen 0.5 s, longer than box 2's passage, it still images box 2 at its edge and
    meets it (met up to a 0.85 s freeze here). Sampling the level, the cell missed box 2's passage, took box 3 for
    it and wrote box 3 off as missing."""
    _stall_once_as_box_1_is_carried(monkeypatch, 0.5)
    result = hil("run", "tracking", "--boxes", BOXES, "--backend", "plc", "--no-record", json=True)
    assert result.code == 0, result.data["faults"]
    _picked_moving(result.data)


def test_a_box_frozen_out_of_its_window_is_written_off_under_its_own_number(hil, monkeypatch):
    """Frozen 1.2 s, the cell sees box 2's edge too late to meet it in the window: box 2 is written off as missed and
    box 3 is met as box 3 (sampling the level, box 2 went unseen and box 3 was written off in its place). Box 2 is
    looked at so late that box 3's edge follows within a box length of belt travel as the cell looks: the filter for
    a chattering beam judges the counts latched at the edges (judged on the counts as the cell looked, box 3's edge
    was dropped as chatter in 1 of 4 runs under CPU burners, and box 3 written off as missing)."""
    _stall_once_as_box_1_is_carried(monkeypatch, 1.2)
    data = hil("run", "tracking", "--boxes", BOXES, "--backend", "plc", "--no-record", json=True).data
    assert [(f["kind"], f["box"]) for f in data["faults"]] == [("box_missed", 2)]
    assert data["boxes_placed"] == 2 and data["stack_valid"]
