"""Cost of recording a run: wall time spent in the recorder and the file size.

Feeds the recorder what a 27-box run produces (joint states and box poses every physics step,
suction every step, one camera frame and nine events per box, a verdict) without running the
physics, so the figures are the recorder's own.

    python tools/bench_recording.py [--boxes 27] [--sim-s 70] [--out PATH]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from hil.config import load_scenario
from hil.recording import NullRecorder, Recorder, summarize_recording

PHASES = ("approach", "descend", "grasp", "lift", "transfer", "lower", "place", "release", "retract")


def synthetic_frame(rng: np.random.Generator, width_px: int = 640, height_px: int = 480) -> np.ndarray:
    """A grey belt with one coloured box and sensor noise, like a camera trigger frame."""
    image = np.full((height_px, width_px, 3), 90, dtype=np.uint8)
    image[200:280, 260:380] = (200, 30, 30)
    noise = rng.normal(0.0, 2.0, image.shape)
    return np.clip(image + noise, 0, 255).astype(np.uint8)


def feed(recorder, *, boxes: int, sim_s: float, dt_s: float, rng: np.random.Generator) -> None:
    """Log a synthetic run of `boxes` boxes over `sim_s` simulated seconds into `recorder`."""
    steps = int(round(sim_s / dt_s))
    per_box = steps // boxes
    sizes = np.tile((0.05, 0.06, 0.01), (boxes, 1))
    colours = np.tile((200, 30, 30), (boxes, 1))
    labels = [f"box {i + 1}" for i in range(boxes)]
    centres = np.column_stack((np.full(boxes, 0.45), np.full(boxes, 0.2), np.full(boxes, 0.105)))
    quats = np.tile((0.0, 0.0, 0.0, 1.0), (boxes, 1))
    frame = synthetic_frame(rng)
    with recorder:
        for k in range(steps):
            t_s = k * dt_s
            w = 2.0 * np.pi * t_s / (per_box * dt_s)
            q = np.array((0.2 + 0.05 * np.sin(w), np.sin(w), 1.2 * np.cos(w), 0.3 * np.sin(2 * w)))
            recorder.joint_state(t_s, q, np.cos(q), -np.sin(q), -np.cos(q))
            present = min(boxes, k // per_box + 1)
            centres[present - 1, 0] = 0.45 + 0.1 * np.cos(w)
            recorder.boxes(
                t_s, centres_m=centres[:present], quaternions_xyzw=quats[:present], sizes_m=sizes[:present],
                colours=colours[:present], labels=labels[:present],
            )
            recorder.suction(t_s, valve_open=(k % per_box) > per_box // 3, switch_made=(k % per_box) > per_box // 3 + 5)
            if k % per_box == 0:
                box = k // per_box + 1
                label = [f"box {box}"]
                outline = [(260, 200), (380, 200), (380, 280), (260, 280)]
                recorder.camera_frame(t_s, frame, centroids_px=[(320.0, 240.0)], outlines_px=[outline], labels=label)
                recorder.vision_estimate(t_s, [(0.4501, 0.2002, 0.11)], [(0.45, 0.2, 0.11)])
            if k % (per_box // len(PHASES)) == 0 and k // per_box < boxes:
                phase = PHASES[(k % per_box) // (per_box // len(PHASES)) % len(PHASES)]
                recorder.phase(t_s, phase, box=k // per_box + 1)
        recorder.verdict(steps * dt_s, passed=True, summary=f"{boxes} boxes placed", report={"boxes_placed": boxes})


def main(argv: list[str] | None = None) -> int:
    """Print the recorder's wall time, the null recorder's, and the recording's size and contents."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--boxes", type=int, default=27)
    parser.add_argument("--sim-s", type=float, default=70.0, help="simulated seconds")
    parser.add_argument("--out", type=Path, help="keep the recording here (default: a temporary file)")
    args = parser.parse_args(argv)
    scenario = load_scenario("default")
    dt_s = scenario.physics.dt_s
    with tempfile.TemporaryDirectory() as tmp:
        path = args.out or Path(tmp) / "bench.rrd"
        start = time.perf_counter()
        feed(NullRecorder(), boxes=args.boxes, sim_s=args.sim_s, dt_s=dt_s, rng=np.random.default_rng(0))
        null_s = time.perf_counter() - start
        start = time.perf_counter()
        feed(Recorder(path, scenario, seed=0), boxes=args.boxes, sim_s=args.sim_s, dt_s=dt_s,
             rng=np.random.default_rng(0))
        wall_s = time.perf_counter() - start
        size_mb = path.stat().st_size / 1e6
        summary = summarize_recording(path)
    steps = int(round(args.sim_s / dt_s))
    print(f"synthetic run: {args.boxes} boxes, {args.sim_s:.0f} s simulated, {steps} steps of {dt_s * 1000:.3f} ms")
    print(f"loop with null recorder:   {null_s:6.3f} s wall")
    print(f"loop with recorder:        {wall_s:6.3f} s wall  ({(wall_s - null_s) / steps * 1e6:.1f} us per step)")
    print(f"recorder share at RTF 15:  {(wall_s - null_s) / (args.sim_s / 15.0) * 100:.1f} % of the wall-time budget")
    print(f"recording size:            {size_mb:6.2f} MB, {len(summary['entities'])} entities, "
          f"{len(summary['events'])} events")
    print(f"j1 position samples:       {summary['entities']['plots/joint/j1/position_deg']}")
    print(f"robot joint transforms:    {summary['entities']['world/scara/joints/j1']} (scene rate)")
    print(f"box batches:               {summary['entities']['world/boxes']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
