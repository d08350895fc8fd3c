"""Sweep planning, perturbation checks, aggregation and reproducer files (no physics)."""

from __future__ import annotations

import numpy as np
import pytest

from hil.config import load_scenario
from hil.errors import ConfigError
from hil.report import Fault, RunReport
from hil.sweep import (
    Perturbation,
    RunResult,
    RunSpec,
    aggregate,
    check_perturbations,
    default_perturbations,
    failure_of,
    plan_runs,
    reproducer_toml,
)


@pytest.fixture(scope="module")
def smoke():
    """The bundled smoke scenario."""
    return load_scenario("smoke")


FRICTION = Perturbation("boxes.friction", 0.4, 0.8)


def test_same_seed_plans_the_same_runs(smoke):
    first = plan_runs(smoke, 5, [FRICTION], np.random.default_rng(3))
    second = plan_runs(smoke, 5, [FRICTION], np.random.default_rng(3))
    assert first == second


def test_different_seeds_plan_different_runs(smoke):
    first = plan_runs(smoke, 5, [FRICTION], np.random.default_rng(3))
    second = plan_runs(smoke, 5, [FRICTION], np.random.default_rng(4))
    assert [s.seed for s in first] != [s.seed for s in second]


def test_planned_values_lie_in_their_ranges(smoke):
    specs = plan_runs(smoke, 50, [FRICTION], np.random.default_rng(0))
    values = [s.values["boxes.friction"] for s in specs]
    assert min(values) >= 0.4 and max(values) <= 0.8
    assert max(values) - min(values) > 0.2  # really spread, not a constant


def test_planned_values_keep_six_significant_digits(smoke):
    specs = plan_runs(smoke, 10, [FRICTION], np.random.default_rng(0))
    assert all(float(f"{s.values['boxes.friction']:.6g}") == s.values["boxes.friction"] for s in specs)


def test_integer_key_is_sampled_as_an_integer(smoke):
    specs = plan_runs(smoke, 20, [Perturbation("vision.open_kernel_px", 1, 5)], np.random.default_rng(0))
    values = {s.values["vision.open_kernel_px"] for s in specs}
    assert all(isinstance(v, int) for v in values) and values <= {1, 2, 3, 4, 5}


def test_integer_key_without_a_whole_number_in_range_is_refused(smoke):
    with pytest.raises(ConfigError, match="no whole number"):
        check_perturbations(smoke, [Perturbation("vision.open_kernel_px", 2.2, 2.8)])


def test_default_perturbations_fit_the_default_scenario():
    scenario = load_scenario("default")
    check_perturbations(scenario, default_perturbations(scenario))  # raises on a bad key or range


def test_default_perturbations_spread_around_the_scenario_values(smoke):
    ranges = {p.key: (p.low, p.high) for p in default_perturbations(smoke)}
    assert ranges["boxes.friction"][0] < smoke.boxes.friction < ranges["boxes.friction"][1]
    assert ranges["boxes.mass_kg"][0] < smoke.boxes.mass_kg < ranges["boxes.mass_kg"][1]
    assert ranges["conveyor.speed_mm_s"][0] < smoke.conveyor.speed_mm_s < ranges["conveyor.speed_mm_s"][1]


def test_unknown_key_is_named(smoke):
    with pytest.raises(ConfigError, match=r"boxes\.stickiness"):
        check_perturbations(smoke, [Perturbation("boxes.stickiness", 0.0, 1.0)])


def test_out_of_range_bound_names_the_key(smoke):
    with pytest.raises(ConfigError, match=r"boxes\.friction"):
        check_perturbations(smoke, [Perturbation("boxes.friction", 0.5, 3.0)])  # schema allows <= 2


def test_non_numeric_key_is_refused(smoke):
    with pytest.raises(ConfigError, match="not a single number"):
        check_perturbations(smoke, [Perturbation("vision.method", 0.0, 1.0)])


def test_seed_cannot_be_varied(smoke):
    with pytest.raises(ConfigError, match="--vary seed"):
        check_perturbations(smoke, [Perturbation("seed", 0.0, 9.0)])


@pytest.mark.parametrize("text", ["boxes.friction", "boxes.friction=0.5", "boxes.friction=a:b",
                                  "boxes.friction=0.8:0.4"])
def test_malformed_vary_is_refused(text):
    with pytest.raises(ConfigError, match="--vary"):
        Perturbation.parse(text)


def test_vary_accepts_negative_bounds():
    assert Perturbation.parse("pallet.yaw_deg=-2:2.5") == Perturbation("pallet.yaw_deg", -2.0, 2.5)


def _result(index, *, ok=True, cycles=(2.0,), errors=(0.1,), kind=None):
    return RunResult(index=index, seed=100 + index, values={"boxes.friction": 0.5}, succeeded=ok,
                     kind=kind, detail="" if ok else "why", cycle_times_s=cycles, placement_errors_mm=errors)


def test_aggregate_pools_every_box_of_every_run(smoke):
    results = [_result(0, cycles=(1.0, 2.0), errors=(0.1, 0.2)), _result(1, cycles=(3.0,), errors=(0.3,))]
    data = aggregate(smoke, results, [FRICTION], seed=0, engine="local", wall_time_s=1.0)
    assert data["cycle_time_s"]["mean"] == pytest.approx(2.0, abs=1e-9)
    assert data["cycle_time_s"]["max"] == pytest.approx(3.0, abs=1e-9)
    assert data["cycle_time_s"]["p95"] == pytest.approx(2.9, abs=1e-9)
    assert data["placement_error_mm"]["mean"] == pytest.approx(0.2, abs=1e-9)


def test_aggregate_lists_failures_with_seed_kind_and_values(smoke):
    results = [_result(0), _result(1, ok=False, kind="no_seal")]
    data = aggregate(smoke, results, [FRICTION], seed=0, engine="local", wall_time_s=1.0)
    assert data["runs"] == 2 and data["succeeded"] == 1 and data["success_rate"] == pytest.approx(0.5)
    assert data["failures"] == [{"run": 1, "seed": 101, "kind": "no_seal", "detail": "why",
                                 "values": {"boxes.friction": 0.5}}]


def test_aggregate_without_placed_boxes_has_null_statistics(smoke):
    data = aggregate(smoke, [_result(0, ok=False, cycles=(), errors=(), kind="no_seal")], [FRICTION],
                     seed=0, engine="local", wall_time_s=1.0)
    assert data["cycle_time_s"] == {"mean": None, "p95": None, "max": None}


def test_failure_kind_is_the_last_fault():
    report = RunReport(scenario="s", seed=1, backend="sim", boxes_requested=3, boxes_placed=1)
    report.faults += [Fault(1.0, 1, "suction_leak", "a"), Fault(2.0, 2, "no_seal", "b")]
    assert failure_of(report) == ("no_seal", "b")


def test_failure_without_a_fault_says_what_is_missing():
    report = RunReport(scenario="s", seed=1, backend="sim", boxes_requested=3, boxes_placed=2, stack_valid=True)
    assert failure_of(report)[0] == "incomplete"


def test_reproducer_file_loads_as_the_run_scenario(smoke, tmp_path):
    spec = RunSpec(index=2, seed=12345, values={"boxes.friction": 0.512345, "conveyor.speed_mm_s": 140.5})
    result = RunResult(index=2, seed=spec.seed, values=spec.values, succeeded=False, kind="no_seal", detail="x")
    path = tmp_path / "repro.toml"
    path.write_text(reproducer_toml(smoke, result))
    loaded = load_scenario(path)
    assert loaded.model_dump(exclude={"source"}) == smoke.with_updates(spec.updates()).model_dump(exclude={"source"})
