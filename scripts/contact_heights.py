"""Where each collided trial of a simulation touched: the height above the floor of the robot
axis' nearest obstacle point at the trial's closest tick, and the axis' distance to obstacles at
the camera's height (what the `point` barrier sees). BENCHMARKS.md's closed-loop notes quote it.

    python scripts/contact_heights.py SIM_WORK      # e.g. sim-work after `make sim`
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from rnbf_cli.sim.scenario import load_scenario
from rnbf_cli.sim.scenes import load_scene
from rnbf_cli.sim.world import World


def contacts(work: Path, scenarios: Path = Path("scenarios")) -> list[dict]:
    worlds: dict[str, World] = {}
    out = []
    for f in sorted(work.glob("trials/*/*/trial/trial.json")):
        d = json.loads(f.read_text())
        if d["outcome"] != "collided" or d["method"] == "nominal":
            continue
        if d["scenario"] not in worlds:
            sc = load_scenario(scenarios / f"{d['scenario']}.yaml")
            worlds[d["scenario"]] = World(load_scene(sc.scene, sc.up, sc.floor_height), sc)
        w = worlds[d["scenario"]]
        ticks = np.load(f.parent / "ticks.npz")
        k = int(np.argmin(ticks["clearance"]))
        w.at(float(ticks["t"][k]))
        xi = (ticks["x"][k], ticks["y"][k], ticks["theta"][k])
        along = w.truth.unsigned_distance(w.axis_points(xi))
        at_camera = w.truth.unsigned_distance(w.camera_pose(xi)[None, :3, 3])[0]
        out.append({"scenario": d["scenario"], "trial": f"{d['method']}-s{d['seed']}",
                    "clearance_m": float(ticks["clearance"][k]), "contact_height_m": float(w.axis[int(np.argmin(along))]),
                    "camera_height_distance_m": float(at_camera)})
    return out


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit(__doc__)
    for c in contacts(Path(sys.argv[1])):
        print(f"{c['scenario']:20s} {c['trial']:14s} clearance {c['clearance_m']:+.3f} m, touched at "
              f"{c['contact_height_m']:.2f} m, {c['camera_height_distance_m']:.2f} m away at camera height")
