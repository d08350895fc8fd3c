"""Vision timing per frame at the scenario resolution: render, imaging chain, detection, plate calibration.

The render of a frame of the cell (belt, pallet, boxes at the end stop) is timed twice: drawing the
whole scene, and drawing only what moves over the world's backdrop of still bodies (what a run does).
With conveyor tracking (e.g. `tracking`) the motion blur of the belt's region is timed too.

    python tools/bench_vision.py [SCENARIO] [--frames N]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from hil.config import load_scenario
from hil.sim import calibration_scene as scene
from hil.sim.bodies import Client
from hil.sim.world import World
from hil.vision.detect import detect
from hil.vision.evaluate import calibrate
from hil.vision.rig import CameraRig


def _median_ms(samples_s: list[float]) -> float:
    return 1000.0 * statistics.median(samples_s)


def main(argv: list[str] | None = None) -> int:
    """Time each stage over N frames of random boxes and print the medians (ms per frame)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default="default")
    parser.add_argument("--frames", type=int, default=20)
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    rng = np.random.default_rng(scenario.seed)
    rig = CameraRig(scenario.camera)
    client = Client.connect()
    render_s, imaging_s, detect_s, blobs = [], [], [], 0
    try:
        scene.add_belt(client, scenario)
        for _ in range(args.frames):
            boxes = scene.add_test_boxes(client, scenario, rig.camera, rng, scenario.vision.calibration.boxes_per_frame)
            start = time.perf_counter()
            frame = rig.render(client)
            rendered = time.perf_counter()
            image = rig.imaging.apply(frame.rgb, rng)
            imaged = time.perf_counter()
            blobs += len(detect(image, scenario.vision))
            detected = time.perf_counter()
            render_s.append(rendered - start)
            imaging_s.append(imaged - rendered)
            detect_s.append(detected - imaged)
            scene.remove_bodies(client, [b.body for b in boxes])
    finally:
        client.disconnect()
    whole_s, layered_s, blur_s = _cell_frames(scenario, rig, args.frames)
    start = time.perf_counter()
    calibrate(scenario, np.random.default_rng(scenario.seed))
    calibrate_s = time.perf_counter() - start
    camera = scenario.camera
    size = f"{camera.width_px}x{camera.height_px}"
    print(f"frames: {args.frames} at {size}, {blobs} blobs detected ({scenario.vision.method})")
    print(f"render (TinyRenderer):         {_median_ms(render_s):7.1f} ms/frame")
    print(f"cell frame, whole scene drawn: {_median_ms(whole_s):7.1f} ms/frame")
    print(f"cell frame over the backdrop:  {_median_ms(layered_s):7.1f} ms/frame")
    if blur_s:
        print(f"motion blur (the belt moving): {_median_ms(blur_s):7.1f} ms/frame")
    print(f"imaging (lens, noise, JPEG):   {_median_ms(imaging_s):7.1f} ms/frame")
    print(f"detection:                     {_median_ms(detect_s):7.1f} ms/frame")
    print(f"calibrate (plate + {scenario.vision.calibration.test_points} test boxes): {calibrate_s:7.2f} s")
    return 0


def _cell_frames(scenario, rig: CameraRig, frames: int) -> tuple[list[float], list[float], list[float]]:
    """Render times of the cell's camera frame, whole and over the backdrop (boxes at the end stop, or on the
    belt with tracking), and of its motion blur with tracking (none with an end stop)."""
    with World(scenario, np.random.default_rng(scenario.seed)) as world:
        world.step_for(3.0)
        backdrop = world.camera_backdrop(rig.camera)
        timings: tuple[list[float], list[float], list[float]] = ([], [], [])
        moving = world.conveyor.moving_region()
        for _ in range(frames):
            for samples, layer in zip(timings, (None, backdrop)):
                start = time.perf_counter()
                rgb = rig.render(world.client, backdrop=layer).rgb
                samples.append(time.perf_counter() - start)
            if moving is not None:
                start = time.perf_counter()
                rig.motion_blurred(rgb, moving)
                timings[2].append(time.perf_counter() - start)
    return timings


if __name__ == "__main__":
    raise SystemExit(main())
