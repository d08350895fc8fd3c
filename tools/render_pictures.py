"""Render the README's pictures: the default cell after a run (docs/scene.png) and what the overhead
camera sees at a trigger, with the detection drawn (docs/camera.png).

Usage: python tools/render_pictures.py [--out docs]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from hil.config import load_scenario
from hil.planning.pallet import pallet_cells
from hil.plots import image_png
from hil.sim.camera import render_overview
from hil.sim.stack import build_pattern
from hil.sim.world import World
from hil.vision.detect import detect, draw_blobs
from hil.vision.rig import CameraRig


def main(argv: list[str] | None = None) -> int:
    """Build the default cell with a full stack and a box at the end stop, and render both pictures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs"), help="output folder (default docs)")
    args = parser.parse_args(argv)
    scenario = load_scenario("default")
    rng = np.random.default_rng(scenario.seed)
    with World(scenario, rng, whole_floor=True) as world:  # the oblique view sees under the camera too
        build_pattern(world, pallet_cells(scenario), rng)
        world.step_for(3.0)  # the feeder's first boxes reach the end stop
        rig = CameraRig(scenario.camera)
        image = rig.capture(world.client, rng)
        image_png(args.out / "camera.png", draw_blobs(image, detect(image, scenario.vision)))
        overview = render_overview(world.client, target_m=(0.42, 0.02, 0.12), distance_m=1.05, yaw_deg=60.0,
                                   pitch_deg=-32.0)
        image_png(args.out / "scene.png", overview)
    print(f"wrote {args.out / 'scene.png'} and {args.out / 'camera.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
