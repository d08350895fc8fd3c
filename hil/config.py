"""Scenario schema and loading: one parser at the boundary, frozen validated types after it.

A scenario is a TOML file in human units (mm, deg, s), with the unit in every key. Loading
resolves `extends` (a base scenario, deep-merged), validates every key, and returns a frozen
`Scenario`. Every problem becomes a one-line `ConfigError` naming the file and the dotted key.

Validation is strict: no string becomes a number or a bool, no bool a number, no float an int
(an int is accepted where a float is wanted, as TOML writes `150` for 150.0); every float is
finite; every number has a physical range.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError, field_validator, model_validator

from hil.errors import ConfigError
from hil.fault_kinds import FAULT_MAGNITUDES, FEEDER_FAULTS, TIMED_FAULTS
from hil.paths import bundled_scenario

# TOML arrays arrive as lists and paths as strings: these fields accept them, their items stay strict.
Lax = Strict(False)

# Bounds shared by many keys: the cell fits in a 10 m cube around the robot, a run lasts at most an hour.
MAX_POSITION_MM = 5000.0
MAX_LENGTH_MM = 10000.0
MAX_TIME_S = 3600.0
# With tracking, a box must have travelled this far on the belt (mm) before its leading face meets the
# trigger photo-eye.
TRIGGER_AFTER_SPAWN_MM = 10.0
# rows x cols x layers: bounded so the pallet's cell list stays small.
MAX_PALLET_CELLS = 1000

PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]
PositionMm = Annotated[float, Field(ge=-MAX_POSITION_MM, le=MAX_POSITION_MM)]
HeightMm = Annotated[float, Field(gt=0, le=MAX_POSITION_MM)]
LengthMm = Annotated[float, Field(gt=0, le=MAX_LENGTH_MM)]
TimeS = Annotated[float, Field(ge=0, le=MAX_TIME_S)]
JointDeg = Annotated[float, Field(ge=-360.0, le=360.0)]
FilePath = Annotated[Path, Lax]


class Section(BaseModel):
    """Base of every scenario section: frozen, no unknown keys, strict types, finite floats."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


# ---------------------------------------------------------------- robot and motors


class RobotConfig(Section):
    """The arm: its URDF (kinematics and limits are read from it) and where it rests."""

    urdf: FilePath = Field(description="URDF path, relative to the scenario file")
    home_z_mm: PositionMm = 250.0
    home_joints_deg: Annotated[tuple[JointDeg, JointDeg, JointDeg], Lax] = (-60.0, 90.0, 0.0)
    min_margin_deg: NonNegativeFloat = Field(5.0, le=45.0)
    elbow: Literal["auto", "left", "right"] = "auto"


class AxisMotor(Section):
    """One stepper and its transmission. Revolute axes use `gear_ratio`; Z uses `screw_lead_mm`."""

    max_speed_deg_s: PositiveFloat = Field(360.0, le=20000.0)
    gear_ratio: PositiveFloat = Field(1.0, le=200.0, description="motor turns per joint turn")
    screw_lead_mm: PositiveFloat | None = Field(None, le=200.0, description="Z travel per motor turn")
    rotor_inertia_kg_m2: NonNegativeFloat = Field(4.8e-5, le=0.1)
    efficiency: float = Field(1.0, gt=0.0, le=1.0, description="transmission efficiency (screw, belt or gear)")


MotorSpeedDegS = Annotated[float, Field(ge=0, le=100000.0)]
MotorTorqueNm = Annotated[float, Field(gt=0, le=100.0)]


def _default_pullout_curve() -> tuple[tuple[float, float], ...]:
    # NEMA 23 with the paper's 2 N·m holding torque on a 36 V microstepping chopper drive: 80 % of
    # holding at standstill, 1.3 N·m at a 3 rev/s corner, then constant power (torque ~ 1/speed).
    return ((0.0, 1.6), (360.0, 1.5), (1080.0, 1.3), (1440.0, 0.975), (2160.0, 0.65), (2880.0, 0.4875),
            (3600.0, 0.39), (4320.0, 0.325))


class MotorsConfig(Section):
    """Stepper drive shared facts and the four axes (z, j1, j2, j3)."""

    steps_per_rev: int = Field(6400, ge=200, le=1_000_000)
    holding_torque_n_m: PositiveFloat = Field(2.0, le=100.0)
    torque_safety_factor: float = Field(1.5, ge=1.0, le=10.0, description="needed torque x this <= pull-out torque")
    pullout_curve: Annotated[tuple[Annotated[tuple[MotorSpeedDegS, MotorTorqueNm], Lax], ...], Lax] = Field(
        default_factory=_default_pullout_curve, max_length=100,
        description="[[motor_speed_deg_s, torque_n_m], ...] ascending in speed",
    )
    z: AxisMotor = AxisMotor(max_speed_deg_s=2880.0, screw_lead_mm=20.0, efficiency=0.9)
    j1: AxisMotor = AxisMotor(gear_ratio=3.0, efficiency=0.95)
    j2: AxisMotor = AxisMotor(gear_ratio=2.0, efficiency=0.95)
    j3: AxisMotor = AxisMotor()

    @field_validator("pullout_curve")
    @classmethod
    def _ascending(cls, curve):
        speeds = [s for s, _ in curve]
        if len(curve) < 2 or speeds != sorted(speeds) or len(set(speeds)) != len(speeds):
            raise ValueError("needs at least two [speed_deg_s, torque_n_m] points with strictly ascending speed")
        return curve

    @model_validator(mode="after")
    def _z_has_lead(self):
        if self.z.screw_lead_mm is None:
            raise ValueError("z.screw_lead_mm is required for the Z axis")
        return self

    @model_validator(mode="after")
    def _curve_covers_speeds(self):
        last = self.pullout_curve[-1][0]
        for name, axis in zip(("z", "j1", "j2", "j3"), self.axes()):
            if axis.max_speed_deg_s > last:
                raise ValueError(f"{name}.max_speed_deg_s = {axis.max_speed_deg_s:g} is beyond the pull-out curve's "
                                 f"last speed {last:g} deg/s")
        return self

    def axes(self) -> tuple[AxisMotor, AxisMotor, AxisMotor, AxisMotor]:
        """The four axes in joint order (z, j1, j2, j3)."""
        return (self.z, self.j1, self.j2, self.j3)


# ---------------------------------------------------------------- conveyor, boxes, pallet


class FeederConfig(Section):
    """When and how boxes are put on the belt."""

    first_at_s: TimeS = 0.0
    interval_s: PositiveFloat = Field(2.5, le=MAX_TIME_S)
    spawn_distance_mm: LengthMm = Field(400.0, description="upstream of the pick point")
    lateral_jitter_mm: NonNegativeFloat = Field(3.0, le=50.0)
    yaw_jitter_deg: NonNegativeFloat = Field(5.0, le=90.0)
    colours: Literal["cycle", "random"] = "cycle"
    max_on_belt: int = Field(2, ge=1, le=100, description="the next box waits while this many are on the belt")


class TrackingConfig(Section):
    """Conveyor tracking: where the arm may follow a moving box, and the photo-eye that triggers its frame."""

    window_mm: LengthMm = Field(120.0, le=1000.0, description="length of the tracking window upstream of pick_x_mm")
    trigger_x_mm: PositionMm = Field(620.0, description="X of the photo-eye beam that triggers the camera frame")
    speed_tol: PositiveFloat = Field(0.05, le=0.5, description="belt speed change (share of the speed planned with) "
                                     "that aborts a pick")


class ConveyorConfig(Section):
    """A belt running in -X. `pick = "end_stop"`: it ends at an end stop and the box resting there is centred on
    the pick point. `pick = "tracking"`: no stop, the belt runs on and the arm picks the box moving, inside the
    tracking window that ends at pick_x_mm (the belt ends half a box length beyond it)."""

    pick: Literal["end_stop", "tracking"] = "end_stop"
    speed_mm_s: PositiveFloat = Field(150.0, le=2000.0)
    length_mm: LengthMm = 800.0
    width_mm: LengthMm = 160.0
    top_z_mm: HeightMm = 100.0
    pick_x_mm: PositionMm = 450.0
    pick_y_mm: PositionMm = 200.0
    friction: PositiveFloat = Field(0.8, le=2.0)
    encoder_counts_per_mm: PositiveFloat = Field(20.0, le=1000.0, description="belt encoder resolution (quadrature "
                                                 "counts per mm of belt travel)")
    feeder: FeederConfig = FeederConfig()
    tracking: TrackingConfig = TrackingConfig()

    @model_validator(mode="after")
    def _trigger_upstream_of_the_window(self):
        if self.pick == "tracking":
            window_start_mm = self.pick_x_mm + self.tracking.window_mm
            if self.tracking.trigger_x_mm <= window_start_mm:
                raise ValueError(f"tracking.trigger_x_mm {self.tracking.trigger_x_mm:g} must lie upstream of the "
                                 f"tracking window (above pick_x_mm + tracking.window_mm = {window_start_mm:g})")
        return self


class Colour(Section):
    """A named box colour (rendered RGB, 0-255)."""

    name: str = Field(min_length=1)
    rgb: Annotated[tuple[int, int, int], Lax]

    @field_validator("rgb")
    @classmethod
    def _byte_range(cls, rgb):
        if any(not 0 <= c <= 255 for c in rgb):
            raise ValueError("each channel must be within 0..255")
        return rgb


def _default_colours() -> tuple[Colour, ...]:
    return (
        Colour(name="red", rgb=(200, 30, 30)),
        Colour(name="yellow", rgb=(230, 200, 30)),
        Colour(name="green", rgb=(40, 170, 60)),
    )


BoxSideMm = Annotated[float, Field(gt=0, le=1000.0)]


class BoxesConfig(Section):
    """The boxes: size (x along the belt, y across, z up), mass, friction, colours and count."""

    count: int = Field(27, ge=1, le=1000)
    size_mm: Annotated[tuple[BoxSideMm, BoxSideMm, BoxSideMm], Lax] = (50.0, 60.0, 10.0)
    mass_kg: PositiveFloat = Field(0.05, le=50.0)
    friction: PositiveFloat = Field(0.6, le=2.0)
    size_tolerance_mm: NonNegativeFloat = Field(0.0, le=5.0)
    colours: Annotated[tuple[Colour, ...], Lax] = Field(default_factory=_default_colours, min_length=1, max_length=100)


class PatternConfig(Section):
    """Pallet cells: `rows` along Y, `cols` along X, `layers` stacked, pitch between cell centres."""

    rows: int = Field(3, ge=1, le=20, description=f"rows x cols x layers <= {MAX_PALLET_CELLS}")
    cols: int = Field(3, ge=1, le=20)
    layers: int = Field(3, ge=1, le=20)
    pitch_x_mm: PositiveFloat = Field(51.0, le=1000.0)
    pitch_y_mm: PositiveFloat = Field(61.0, le=1000.0)
    order: Annotated[tuple[int, ...], Lax] | None = Field(
        None, description="placing order in every layer: the cells 1..rows x cols, numbered row by row "
        "(omitted: row by row)")

    @field_validator("order")
    @classmethod
    def _each_cell_once(cls, order, info):
        per_layer = info.data.get("rows", 0) * info.data.get("cols", 0)
        if order is not None and sorted(order) != list(range(1, per_layer + 1)):
            raise ValueError(f"must name each of the cells 1..{per_layer} once (rows x cols), got {list(order)}")
        return order

    @model_validator(mode="after")
    def _bounded_cells(self):
        cells = self.rows * self.cols * self.layers
        if cells > MAX_PALLET_CELLS:
            raise ValueError(f"rows x cols x layers = {cells} exceeds {MAX_PALLET_CELLS} cells")
        return self


class PalletConfig(Section):
    """Pallet pose and pattern. `tool_yaw_deg` fixes the tool yaw at place; omit it to leave it free."""

    centre_x_mm: PositionMm = 500.0
    centre_y_mm: PositionMm = -140.0
    top_z_mm: HeightMm = 100.0
    size_mm: Annotated[tuple[LengthMm, LengthMm], Lax] = (160.0, 190.0)
    yaw_deg: float = Field(0.0, ge=-180.0, le=180.0)
    box_yaw_deg: float = Field(0.0, ge=-180.0, le=180.0)
    tool_yaw_deg: float | None = Field(None, ge=-180.0, le=180.0)
    pattern: PatternConfig = PatternConfig()


# ---------------------------------------------------------------- camera and vision


class DistortionConfig(Section):
    """Brown-Conrady lens distortion coefficients (OpenCV order k1, k2, p1, p2, k3)."""

    k1: float = Field(-0.02, ge=-1.0, le=1.0)
    k2: float = Field(0.005, ge=-1.0, le=1.0)
    p1: float = Field(0.0005, ge=-0.1, le=0.1)
    p2: float = Field(-0.0005, ge=-0.1, le=0.1)
    k3: float = Field(0.0, ge=-1.0, le=1.0)


class CameraConfig(Section):
    """Fixed overhead camera looking straight down; image u to the right, v down."""

    position_mm: Annotated[tuple[PositionMm, PositionMm, PositionMm], Lax] = (450.0, 200.0, 700.0)
    yaw_deg: float = Field(0.0, ge=-180.0, le=180.0)
    fov_deg: PositiveFloat = Field(25.0, le=120.0, description="vertical field of view")
    width_px: int = Field(640, ge=64, le=4096)
    height_px: int = Field(480, ge=48, le=4096)
    noise_std: NonNegativeFloat = Field(2.0, le=50.0, description="sensor noise, grey levels (0-255)")
    exposure_gain: PositiveFloat = Field(1.0, le=10.0)
    exposure_ms: NonNegativeFloat = Field(1.0, le=100.0, description="shutter time (a moving box is blurred by "
                                          "its travel in it)")
    jpeg_quality: int = Field(90, ge=10, le=100)
    distortion: DistortionConfig = DistortionConfig()


class HsvBounds(Section):
    """Inclusive HSV bounds in OpenCV units: H 0-179, S and V 0-255."""

    low: Annotated[tuple[int, int, int], Lax]
    high: Annotated[tuple[int, int, int], Lax]

    @model_validator(mode="after")
    def _ranges(self):
        for name, bound in (("low", self.low), ("high", self.high)):
            if not (0 <= bound[0] <= 179 and 0 <= bound[1] <= 255 and 0 <= bound[2] <= 255):
                raise ValueError(f"{name} must be H 0..179, S 0..255, V 0..255")
        if any(lo > hi for lo, hi in zip(self.low[1:], self.high[1:])):
            raise ValueError("low S/V must not exceed high S/V (a low H above high H wraps through red)")
        return self


def _default_hsv() -> dict[str, HsvBounds]:
    return {
        "red": HsvBounds(low=(170, 120, 70), high=(8, 255, 255)),
        "yellow": HsvBounds(low=(20, 120, 70), high=(35, 255, 255)),
        "green": HsvBounds(low=(45, 100, 50), high=(85, 255, 255)),
    }


class CalibrationConfig(Section):
    """The circle plate and the pixel-to-world model."""

    model: Literal["quadratic", "homography"] = "quadratic"
    plate_cols: int = Field(8, ge=2, le=40)
    plate_rows: int = Field(5, ge=2, le=40)
    spacing_mm: PositiveFloat = Field(40.0, le=500.0,
                                      description="between circle centres (8 x 5 at 40 mm spans the view)")
    circle_diameter_mm: PositiveFloat = Field(16.0, le=200.0, description="white discs on the dark plate")
    plate_height: Literal["box_top", "belt"] = "box_top"
    test_points: int = Field(120, ge=6, le=100000, description="test boxes measured against ground truth")
    boxes_per_frame: int = Field(6, ge=1, le=50, description="test boxes rendered together in one image")
    goal_mean_mm: PositiveFloat = Field(0.25, le=100.0, description="accuracy goal: mean |error| in X and in Y")
    goal_max_mm: PositiveFloat = Field(1.0, le=100.0, description="accuracy goal: max |error| in X and in Y")
    file: FilePath | None = Field(None, description="saved coefficients JSON, relative to the scenario")

    @model_validator(mode="after")
    def _circles_apart(self):
        if self.circle_diameter_mm >= self.spacing_mm:
            raise ValueError("circle_diameter_mm must be smaller than spacing_mm")
        return self


class VisionConfig(Section):
    """Detection method and its parameters."""

    method: Literal["hsv", "otsu"] = "hsv"
    colours: dict[str, HsvBounds] = Field(default_factory=_default_hsv)
    open_kernel_px: int = Field(3, ge=1, le=51)
    close_kernel_px: int = Field(5, ge=1, le=51)
    min_area_px: PositiveFloat = Field(400.0, le=4096.0 * 4096.0)
    calibration: CalibrationConfig = CalibrationConfig()


# ---------------------------------------------------------------- motion, suction, physics


# Accelerations and jerks in the file's units (mm or deg per s² and s³): far above any stepper's reach.
MAX_ACCEL = 1.0e6
MAX_JERK = 1.0e9
JointAccel = Annotated[float, Field(gt=0, le=MAX_ACCEL)]
JointJerk = Annotated[float, Field(gt=0, le=MAX_JERK)]


class MotionConfig(Section):
    """Joint-space limits beyond the motors' speed, heights, dwells and blending."""

    z_max_accel_mm_s2: PositiveFloat = Field(6000.0, le=MAX_ACCEL,
                                             description="Z acceleration limit (checked by the torque check)")
    z_max_jerk_mm_s3: PositiveFloat = Field(300000.0, le=MAX_JERK, description="Z jerk limit")
    joint_max_accel_deg_s2: Annotated[tuple[JointAccel, JointAccel, JointAccel], Lax] = Field(
        (320.0, 640.0, 3000.0), description="j1, j2, j3 acceleration limits")
    joint_max_jerk_deg_s3: Annotated[tuple[JointJerk, JointJerk, JointJerk], Lax] = Field(
        (6400.0, 12800.0, 60000.0), description="j1, j2, j3 jerk limits")
    approach_height_mm: PositiveFloat = Field(25.0, le=1000.0, description="above the grasp/place height")
    clearance_margin_mm: NonNegativeFloat = Field(5.0, le=1000.0, description="above the stack top or the belt boxes")
    blend: bool = Field(True, description="overlap vertical and horizontal motion above the clearance height")
    arch: bool = Field(True, description="with blend: lift, move and descend as one leg checked against the "
                                         "cell's real obstacles (the arm moves while Z still rises or falls)")
    global_choice: bool = Field(True, description="choose every box's elbows and flip together over the whole "
                                                  "pallet (false: box by box)")
    column_tol_mm: NonNegativeFloat = Field(0.5, le=10.0, description="arch legs: how far the part may drift "
                                            "sideways while still in contact height of what it stands on or beside")
    grasp_dwell_s: NonNegativeFloat = Field(0.10, le=10.0, description="standstill at the pick while the vacuum builds")
    release_dwell_s: NonNegativeFloat = Field(0.10, le=10.0,
                                              description="standstill at the place while the box lets go")
    control_dt_s: float = Field(1.0 / 240.0, ge=1.0e-4, le=0.1)


class SuctionConfig(Section):
    """Cup geometry, vacuum level and the grip-break logic."""

    cup_diameter_mm: PositiveFloat = Field(20.0, le=200.0)
    vacuum_kpa: PositiveFloat = Field(60.0, le=101.0, description="below ambient")
    friction: PositiveFloat = Field(0.5, le=2.0, description="cup rubber on box")
    safety_factor: PositiveFloat = Field(1.0, le=10.0)
    break_steps: int = Field(3, ge=1, le=1000)
    seal_distance_mm: PositiveFloat = Field(2.0, le=50.0)
    seal_tilt_deg: PositiveFloat = Field(5.0, le=90.0)
    seal_slip_mm_s: PositiveFloat = Field(20.0, le=1000.0, description="the lip seals only while it slides over "
                                          "the box face slower than this (a box picked moving)")
    release_time_s: NonNegativeFloat = Field(0.05, le=10.0)


class PhysicsConfig(Section):
    """Physics engine settings."""

    dt_s: float = Field(1.0 / 240.0, ge=1.0e-4, le=0.05)
    solver_iterations: int = Field(50, ge=1, le=1000)
    gravity_m_s2: float = Field(-9.81, ge=-100.0, le=0.0)
    drive_position_gain: float = Field(1.0, gt=0.0, le=1.0,
                                       description="joint drive positionGain (1 = reach the target in one step)")
    drive_velocity_gain: float = Field(1.0, gt=0.0, le=1.0,
                                       description="joint drive velocityGain on the target velocity")
    rest_sleep_s: float = Field(
        0.3, ge=0.0, le=10.0,
        description="a box off the belt still this long is put to sleep (0: Bullet's own 2 s only)",
    )
    rest_speed_mm_s: float = Field(1.0, gt=0.0, le=100.0, description="a box slower than this counts as still")
    rest_spin_deg_s: float = Field(1.0, gt=0.0, le=100.0, description="a box turning slower than this counts as still")


class StackConfig(Section):
    """Stack verdict tolerances and the placement jitter used by `hil stack`."""

    position_tol_mm: PositiveFloat = Field(2.0, le=1000.0)
    yaw_tol_deg: PositiveFloat = Field(2.0, le=180.0)
    tilt_tol_deg: PositiveFloat = Field(1.0, le=90.0)
    drift_tol_mm: PositiveFloat = Field(0.1, le=1000.0)
    settle_s: PositiveFloat = Field(5.0, le=MAX_TIME_S)
    drop_height_mm: NonNegativeFloat = Field(3.0, le=50.0)
    placement_jitter_mm: NonNegativeFloat = Field(0.3, le=20.0)
    placement_yaw_jitter_deg: NonNegativeFloat = Field(0.3, le=20.0)
    place_interval_s: PositiveFloat = Field(0.3, le=10.0, description="time between box releases in `hil stack`")


# The injectable kinds of `hil.fault_kinds.FAULT_KINDS` (a test keeps the two the same).
FaultKind = Literal[
    "suction_leak",
    "missing_box",
    "box_rotated",
    "box_offset",
    "conveyor_jam",
    "belt_speed_change",
    "camera_blackout",
    "camera_overexposure",
    "calibration_drift",
    "plc_comm_loss",
    "plc_following_error",
]




class FaultConfig(Section):
    """One fault injected into the plant, triggered at a box number (1-based, feed order) or a simulated time.

    Feeder faults (missing_box, box_rotated, box_offset) need `box`. `duration_s` (omitted: to the
    end of the run; for suction_leak a momentary loss) applies to TIMED_FAULTS. `magnitude` is in
    the kind's unit and has a default (`FAULT_MAGNITUDES`); the other kinds have no size.
    """

    kind: FaultKind
    box: int | None = Field(None, ge=1, le=1000, description="trigger: box number in feed order, at most boxes.count")
    at_s: TimeS | None = Field(None, description="trigger: simulated time")
    duration_s: PositiveFloat | None = Field(None, le=MAX_TIME_S, description="how long the fault lasts")
    magnitude: float | None = Field(None, description="size in the kind's unit (FAULT_MAGNITUDES)")

    @model_validator(mode="after")
    def _one_trigger(self):
        if (self.box is None) == (self.at_s is None):
            raise ValueError("give exactly one trigger: box or at_s")
        return self

    @model_validator(mode="after")
    def _fits_kind(self):
        if self.kind in FEEDER_FAULTS and self.box is None:
            raise ValueError(f"{self.kind} changes a box on the feeder: give box, not at_s")
        if self.duration_s is not None and self.kind not in TIMED_FAULTS:
            raise ValueError(f"duration_s does not apply to {self.kind}")
        if self.magnitude is not None:
            if self.kind not in FAULT_MAGNITUDES:
                raise ValueError(f"magnitude does not apply to {self.kind}")
            unit, _, low, high = FAULT_MAGNITUDES[self.kind]
            if not low <= self.magnitude <= high:
                raise ValueError(f"magnitude for {self.kind} must be within {low:g}..{high:g} ({unit})")
        return self

    @property
    def size(self) -> float:
        """The magnitude, or the kind's default (0 for kinds without a size)."""
        if self.magnitude is not None:
            return self.magnitude
        return FAULT_MAGNITUDES[self.kind][1] if self.kind in FAULT_MAGNITUDES else 0.0


class BackendConfig(Section):
    """Which backend executes the plan, and the PLC link settings."""

    kind: Literal["sim", "plc"] = "sim"
    plc_url: str | None = Field(None, description="tcp://HOST:PORT, rtu://PORT?baud=..., ascii://PORT?...")
    segment_ms: PositiveFloat = Field(10.0, ge=1.0, le=100.0, description="PLC segment time, whole ms")
    heartbeat_timeout_ms: PositiveFloat = Field(500.0, ge=10.0, le=30000.0, description="PLC watchdog time, whole ms")
    poll_ms: PositiveFloat = Field(20.0, ge=1.0, le=1000.0, description="PLC status poll and heartbeat period")
    response_timeout_ms: PositiveFloat = Field(100.0, ge=10.0, le=10000.0, description="Modbus reply timeout, at "
                                               "most a quarter of the watchdog time")

    @field_validator("segment_ms", "heartbeat_timeout_ms")
    @classmethod
    def _whole_ms(cls, value):
        if value != int(value):
            raise ValueError("must be a whole number of milliseconds (the PLC counts in ms)")
        return value

    @model_validator(mode="after")
    def _reply_timeout_fits_the_watchdog(self):
        # A reply that never comes holds the line for the timeout and the retry after it; nothing, the
        # heartbeat included, can be sent meanwhile. Two of them must fit in half the watchdog time.
        if self.response_timeout_ms > self.heartbeat_timeout_ms / 4.0:
            raise ValueError(f"response_timeout_ms {self.response_timeout_ms:g} must be at most a quarter of "
                             f"heartbeat_timeout_ms ({self.heartbeat_timeout_ms / 4.0:g}): a lost reply holds the "
                             "link that long before the retry")
        return self


class Scenario(Section):
    """A whole validated scenario. `source` is the file it was read from."""

    name: str = Field(min_length=1)
    description: str = ""
    seed: int = Field(0, ge=0, le=2**63 - 1)
    robot: RobotConfig
    motors: MotorsConfig = MotorsConfig()
    conveyor: ConveyorConfig = ConveyorConfig()
    boxes: BoxesConfig = BoxesConfig()
    pallet: PalletConfig = PalletConfig()
    camera: CameraConfig = CameraConfig()
    vision: VisionConfig = VisionConfig()
    motion: MotionConfig = MotionConfig()
    suction: SuctionConfig = SuctionConfig()
    physics: PhysicsConfig = PhysicsConfig()
    stack: StackConfig = StackConfig()
    faults: Annotated[tuple[FaultConfig, ...], Lax] = Field((), max_length=100)
    backend: BackendConfig = BackendConfig()
    source: FilePath | None = Field(None, exclude=True)

    @model_validator(mode="after")
    def _boxes_reach_belt_speed_before_the_trigger(self):
        conveyor = self.conveyor
        if conveyor.pick == "tracking":
            # A box put on the belt takes a few mm to reach the belt's speed; its one frame must show it at speed.
            spawn_face_mm = conveyor.pick_x_mm + conveyor.feeder.spawn_distance_mm - self.boxes.size_mm[0] / 2.0
            if conveyor.tracking.trigger_x_mm > spawn_face_mm - TRIGGER_AFTER_SPAWN_MM:
                raise ValueError(f"conveyor.tracking.trigger_x_mm {conveyor.tracking.trigger_x_mm:g} must lie at least "
                                 f"{TRIGGER_AFTER_SPAWN_MM:g} mm downstream of the leading face of a box the feeder "
                                 f"puts on the belt (x = {spawn_face_mm:g} mm: pick_x_mm + feeder.spawn_distance_mm "
                                 "- half a box length), so the box is at the belt's speed when it is imaged")
        return self

    @model_validator(mode="after")
    def _boxes_fit_pallet(self):
        cells = self.pallet.pattern.rows * self.pallet.pattern.cols * self.pallet.pattern.layers
        if self.boxes.count > cells:
            raise ValueError(f"boxes.count = {self.boxes.count} exceeds the {cells} pallet cells")
        return self

    def with_updates(self, updates: dict[str, Any]) -> Scenario:
        """A copy with dotted-path overrides (`{"boxes.count": 3}`), validated like a file."""
        data = self.model_dump(mode="python", exclude={"source"})
        for dotted, value in updates.items():
            _set_dotted(data, dotted, value)
        return _validate(data, self.source or Path("<overrides>"))


# ---------------------------------------------------------------- loading


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A scenario file path, or the name of a bundled one (`default`, `smoke`, `paper`)."""
    path = Path(name_or_path)
    if path.suffix != ".toml" and not path.exists():
        bundled = bundled_scenario(str(name_or_path))
        if bundled.exists():
            return bundled
    return path


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Read, merge (`extends`), validate and freeze a scenario file."""
    path = resolve_scenario_path(name_or_path)
    data = _read_with_extends(path, seen=())
    return _validate(data, path)


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read ({exc})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: TOML syntax error: {exc}") from None


def _read_with_extends(path: Path, seen: tuple[Path, ...]) -> dict[str, Any]:
    data = _read_toml(path)
    base_name = data.pop("extends", None)
    if base_name is None:
        return _absolutize_paths(data, path.parent)
    if not isinstance(base_name, str):
        raise ConfigError(f"{path}: extends: must be a path string")
    base_path = (path.parent / base_name).resolve()
    if base_path in seen:
        raise ConfigError(f"{path}: extends: cycle through {base_path}")
    base = _read_with_extends(base_path, seen + (base_path,))
    return _deep_merge(base, _absolutize_paths(data, path.parent))


_PATH_KEYS = (("robot", "urdf"), ("vision", "calibration", "file"))


def _absolutize_paths(data: dict[str, Any], base_dir: Path) -> dict[str, Any]:
    # Paths are relative to the file that names them, so an `extends` chain keeps them right.
    for keys in _PATH_KEYS:
        node: Any = data
        for key in keys[:-1]:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict) and isinstance(node.get(keys[-1]), str):
            node[keys[-1]] = str((base_dir / node[keys[-1]]).resolve())
    return data


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def dotted_parent(data: dict[str, Any], dotted: str) -> tuple[dict[str, Any], str] | None:
    """The table holding the dotted key's last part (`"conveyor.feeder.interval_s"`) and that part, or None
    when the key does not exist in `data` (nested dicts). The one walk over dotted scenario keys."""
    *path, last = dotted.split(".")
    node: Any = data
    for key in path:
        if not isinstance(node, dict) or key not in node:
            return None
        node = node[key]
    if not isinstance(node, dict) or last not in node:
        return None
    return node, last


def _set_dotted(data: dict[str, Any], dotted: str, value: Any) -> None:
    found = dotted_parent(data, dotted)
    if found is None:
        raise ConfigError(f"{dotted}: no such scenario key")
    node, last = found
    node[last] = value


def _validate(data: dict[str, Any], path: Path) -> Scenario:
    try:
        scenario = Scenario.model_validate({**data, "source": path})
    except ValidationError as exc:
        raise ConfigError(f"{path}: {_describe(exc)}") from None
    _check_fault_boxes(scenario, path)
    if not scenario.robot.urdf.is_file():
        raise ConfigError(f"{path}: robot.urdf: file not found: {scenario.robot.urdf}")
    calibration_file = scenario.vision.calibration.file
    if calibration_file is not None and not calibration_file.is_file():
        raise ConfigError(f"{path}: vision.calibration.file: file not found: {calibration_file}")
    return scenario


def _check_fault_boxes(scenario: Scenario, path: Path) -> None:
    """A fault triggered at a box the run never feeds would silently never fire."""
    count = scenario.boxes.count
    for index, fault in enumerate(scenario.faults):
        if fault.box is not None and fault.box > count:
            raise ConfigError(f"{path}: faults.{index}.box: {fault.box} is beyond boxes.count = {count}")


# Keys a scenario file must not carry, with what to do instead: a file alone must never open real hardware.
_COMMAND_LINE_ONLY = {"backend.allow_hardware": "not a scenario setting; pass --allow-hardware on the command line"}


def _describe(exc: ValidationError) -> str:
    """The first validation problem as `dotted.key: message (got value)`; a command-line-only key comes first."""
    errors = exc.errors()
    error = next((e for e in errors if _dotted(e) in _COMMAND_LINE_ONLY), errors[0])
    loc = _dotted(error)
    message = error["msg"]
    if error["type"] == "extra_forbidden":
        message = _COMMAND_LINE_ONLY.get(loc, "unknown key")
    elif error["type"] == "missing":
        message = "missing required key"
    elif error["type"] == "path_type":
        message = "should be a path string"
    got = error.get("input")
    shown = "" if error["type"] in ("missing", "extra_forbidden") or isinstance(got, dict) else f" (got {got!r})"
    more = len(errors) - 1
    tail = f"; and {more} more problem{'s' if more > 1 else ''}" if more else ""
    if error["type"] == "value_error":  # a validator's own message: it names the keys it concerns
        message = message.removeprefix("Value error, ")
    return f"{loc}: {message}{shown}{tail}" if loc else f"{message}{tail}"


def _dotted(error) -> str:
    return ".".join(str(part) for part in error["loc"])
