"""Wire a scenario to its backend, calibration and recorder, run the cell, and close everything.

`execute_run` is what `hil run` (and a sweep) calls. Ctrl-C, SIGTERM or an error still stop the
arm, close the backend (a PLC's axes are stopped and its watchdog disarmed) and leave a complete
recording whose last entries say what happened.
"""

from __future__ import annotations

import time
from contextlib import ExitStack, suppress
from pathlib import Path

import numpy as np

from hil.cell import CellRun, ProgressHook
from hil.config import Scenario
from hil.errors import PlanningError
from hil.faults import FaultInjector
from hil.plc.client import PlcError, PlcFault, PlcNotHome
from hil.recording import default_recording_path, open_recorder, sigterm_raises
from hil.report import Fault, RunReport
from hil.vision.evaluate import scenario_calibration
from hil.vision.rig import CameraRig


class _TrafficLog:
    """Modbus requests and pulse counts into the recording, on the twin's timeline."""

    def __init__(self, recorder):
        self.recorder = recorder
        self.world = None

    def __call__(self, traffic) -> None:
        self.recorder.modbus_request(self.world.time_s if self.world else 0.0, traffic.kind, traffic.latency_s)


def open_backend(scenario: Scenario, rng: np.random.Generator, recorder, *, gui: bool = False,
                 allow_hardware: bool = False, reset_plc: bool = False):
    """The scenario's backend: `SimBackend`, or `PlcBackend` (embedded emulator when no `plc_url`)."""
    if scenario.backend.kind == "plc":
        from hil.backend.plc import PlcBackend

        traffic = _TrafficLog(recorder)
        backend = PlcBackend.connect(scenario, rng, url=scenario.backend.plc_url, on_traffic=traffic,
                                     allow_hardware=allow_hardware, reset_fault=reset_plc, gui=gui)
        traffic.world = backend.world
        backend.on_pulses = recorder.pulses
        return backend
    from hil.backend.sim import SimBackend

    return SimBackend.from_scenario(scenario, rng, gui=gui)


def dry_run(scenario: Scenario) -> RunReport:
    """The same scenario on the simulator without its injected faults, unrecorded: what must succeed before a
    PLC gets its first write."""
    return execute_run(scenario.with_updates({"backend.kind": "sim", "faults": []}), record=None)


def execute_run(
    scenario: Scenario,
    *,
    record: Path | bool | None = True,
    blend: bool | None = None,
    gui: bool = False,
    allow_hardware: bool = False,
    reset_plc: bool = False,
    on_progress: ProgressHook | None = None,
) -> RunReport:
    """Run the scenario. `record`: a path, True for `runs/TIME_NAME.rrd`, None/False for no recording."""
    wall_start = time.perf_counter()
    world_rng, camera_rng, calibration_rng = np.random.default_rng(scenario.seed).spawn(3)
    path = default_recording_path(scenario.name) if record is True else (record or None)
    rig = CameraRig(scenario.camera)
    calibration = scenario_calibration(scenario, calibration_rng, rig=rig)
    with ExitStack() as stack:
        stack.enter_context(sigterm_raises())
        recorder = open_recorder(path, scenario, seed=scenario.seed, backend=scenario.backend.kind)
        stack.enter_context(recorder)  # its __enter__ returns itself
        try:
            backend = open_backend(scenario, world_rng, recorder, gui=gui, allow_hardware=allow_hardware,
                                   reset_plc=reset_plc)
        except (PlcError, PlanningError) as exc:
            return _not_started(scenario, recorder, exc, path, wall_start)
        stack.callback(backend.close)
        stack.callback(_stop_quietly, backend)  # runs before close: never leave an axis moving
        FaultInjector.attach(scenario, backend, rig)
        cell = CellRun(scenario, backend.world, backend, calibration, camera_rng, recorder=recorder, blend=blend,
                       on_progress=on_progress, rig=rig)
        report = cell.run()
        if scenario.backend.kind == "plc":
            report.plc_link = backend.link_figures()
        report.wall_time_s = time.perf_counter() - wall_start
        report.recording = None if path is None else str(path)
        data = report.to_json()
        recorder.verdict(backend.world.time_s, passed=report.succeeded, summary=_summary(data), report=data)
    return report


def _not_started(scenario: Scenario, recorder, exc: Exception, path: Path | None, wall_start: float) -> RunReport:
    """The report (and the recording's last entries) of a run whose backend could not be opened: nothing moved."""
    detail = f"{exc}; nothing moved"
    if isinstance(exc, PlcNotHome):
        kind = "plc_not_home"
    elif isinstance(exc, PlcFault):
        kind = "plc_fault_at_start"
        detail = f"{exc}, latched before this run; nothing moved: check the cell, then run again with --reset-plc"
    else:
        kind = "plc_connect"
    report = RunReport(scenario=scenario.name, seed=scenario.seed, backend=scenario.backend.kind,
                       boxes_requested=scenario.boxes.count)
    report.faults.append(Fault(time_s=0.0, box=None, kind=kind, detail=detail, recovery="stop"))
    report.wall_time_s = time.perf_counter() - wall_start
    report.recording = None if path is None else str(path)
    recorder.fault(0.0, kind, detail)
    data = report.to_json()
    recorder.verdict(0.0, passed=False, summary=_summary(data), report=data)
    return report


def _stop_quietly(backend) -> None:
    # The link may already be gone; the PLC watchdog then stops the axes itself.
    with suppress(Exception):
        backend.stop()


def _summary(data: dict) -> str:
    cycle = data["cycle_time_s"]["mean"]
    return (f"{data['boxes_placed']}/{data['boxes_requested']} boxes placed, stack "
            f"{'valid' if data['stack_valid'] else 'INVALID'}, mean cycle "
            f"{'-' if cycle is None else f'{cycle:.3f} s'}, {len(data['faults'])} fault(s)")
