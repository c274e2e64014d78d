"""Is a barrier sound? Random robot poses over a scenario's world, judged with the scene's true
distance: a counterexample is a pose where the barrier allows the robot (h >= 0) while an
obstacle lies inside its body. A sound barrier has none, however many poses are drawn.

The body is the robot's cylinder, from the floor to its top. An obstacle is inside it when the
true distance from some point of its axis, sampled every FINE_STEP (far finer than any barrier
samples), is under the radius: the unsigned distance to the obstacles' surfaces, as a trial's
clearance reads it. (A scanned mesh is not watertight, so the sign of its distance, which the
barriers read through the parametric field, flips in places: wrong either way, a distance's
magnitude is still the unsigned one, and the Lipschitz argument of control/barrier.py holds.)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

FINE_STEP = 0.01  # metres between the axis samples that judge a collision
BATCH = 2000  # poses per query


def random_poses(world, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) planar poses (x, y, heading) uniform over the scene's bounding box."""
    lo, hi = world.scene.bounds
    pts = lo + (hi - lo) * rng.random((n, 3))
    xy = world.frame.to_plane(pts)
    return np.column_stack([xy, rng.uniform(-np.pi, np.pi, n)])


def collides(world, poses: np.ndarray) -> np.ndarray:
    """Whether an obstacle lies inside the robot's cylinder at each pose."""
    rob = world.scenario.robot
    heights = np.arange(0.0, rob.height + 1e-9, FINE_STEP)
    base = world.frame.to_world(poses[:, :2])
    pts = (base[:, None, :] + heights[None, :, None] * world.frame.up).reshape(-1, 3)
    d = world.truth.unsigned_distance(pts)
    return d.reshape(len(poses), -1).min(axis=1) < rob.radius


def check_world(world, barriers: dict, poses: np.ndarray) -> dict:
    """Per barrier: poses, collisions among them, and counterexamples (h >= 0 and a collision)."""
    hit = np.concatenate([collides(world, poses[i : i + BATCH]) for i in range(0, len(poses), BATCH)])
    out = {}
    for name, barrier in barriers.items():
        h = np.concatenate([barrier.values(world.parametric, poses[i : i + BATCH, :2]) for i in range(0, len(poses), BATCH)])
        out[name] = {"poses": len(poses), "collisions": int(hit.sum()), "counterexamples": int((hit & (h >= 0)).sum())}
    return out


def soundness(scenarios: list[Path], poses: int, seed: int = 0, barriers=None, margin: float = 0.0) -> dict:
    """Draw `poses` random poses over the scenarios' worlds (split evenly; a scenario whose events
    change the scene splits its share over each state of it) and count each barrier's
    counterexamples with the true SDF, at `margin` beyond the radius (0: the strictest)."""
    from rnbf_cli.control.barrier import FIELD_BARRIERS, RobotShape, make_barrier
    from rnbf_cli.sim.scenario import load_scenario
    from rnbf_cli.sim.scenes import load_scene
    from rnbf_cli.sim.world import World

    rng = np.random.default_rng(seed)
    names = list(barriers or FIELD_BARRIERS)
    per = -(-poses // len(scenarios))
    rows, total = [], {b: {"poses": 0, "collisions": 0, "counterexamples": 0} for b in names}
    for path in scenarios:
        sc = load_scenario(path)
        world = World(load_scene(sc.scene, sc.up, sc.floor_height), sc)
        shape = RobotShape(sc.robot.radius, sc.robot.height, 0.0, sc.camera.height)
        made = {b: make_barrier(b, world.frame, shape, margin) for b in names}
        states = sorted({0.0, *(e.at_s for e in sc.events)})
        for t in states:
            world.at(t)
            res = check_world(world, made, random_poses(world, -(-per // len(states)), rng))
            rows.append({"scenario": sc.name, "at_s": t, "barriers": res})
            for b in names:
                for k in total[b]:
                    total[b][k] += res[b][k]
    return {
        "poses": sum(r["barriers"][names[0]]["poses"] for r in rows),
        "seed": seed,
        "margin_m": margin,
        "worlds": rows,
        "total": total,
    }
