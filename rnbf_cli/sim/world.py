"""The simulated world at one moment: what the camera renders and what the robot may not touch.

A scenario's events add or remove boxes at set times (a quasi-static change); `World.at(t)`
rebuilds the renderer and the ground truth when the scene changes, and only then.
"""

from __future__ import annotations

import math

import numpy as np

from rnbf_cli.sim.scenario import Scenario
from rnbf_cli.sim.scenes import Scene

EVENT_RGB = (0.90, 0.60, 0.10)
AXIS_STEP = 0.05  # metres between the robot-axis samples of the true clearance


class World:
    def __init__(self, scene: Scene, scenario: Scenario):
        from rnbf_cli.sim.scenario import plane_of

        self.scene, self.scenario = scene, scenario
        self.frame = plane_of(scene)
        r = scenario.robot
        self.axis = np.arange(AXIS_STEP, r.height + 1e-9, AXIS_STEP)  # heights above the floor
        self._boxes: tuple = ()
        self._build()

    def _build(self) -> None:
        from rnbf_cli.thirdparty import open3d

        o3d = open3d()

        from rnbf_cli.fields.mesh_field import SignedMeshField
        from rnbf_cli.render.raycast import MeshRenderer

        mesh, obstacles = o3d.geometry.TriangleMesh(self.scene.mesh), o3d.geometry.TriangleMesh(self.scene.obstacles)
        from rnbf_cli.render.shapes import box_mesh

        for lo, hi in self._boxes:
            b = box_mesh(lo, hi, EVENT_RGB)
            b.compute_triangle_normals()
            mesh += b
            obstacles += b
        obstacles.compute_triangle_normals()
        self.renderer = MeshRenderer(mesh)
        self.truth = MeshRenderer(obstacles)  # unsigned distance to what the robot may not touch
        self.parametric = SignedMeshField(obstacles, label="ground truth")

    def at(self, t: float) -> bool:
        """Apply the events due by time t; True when the scene changed."""
        boxes = []
        for e in sorted(self.scenario.events, key=lambda e: e.at_s):
            if e.at_s <= t + 1e-9:
                if e.add_box:
                    boxes.append(e.add_box)
                if e.remove_box and e.remove_box in boxes:
                    boxes.remove(e.remove_box)
        boxes = tuple(boxes)
        if boxes == self._boxes:
            return False
        self._boxes = boxes
        self._build()
        return True

    # -- the robot in the world ----------------------------------------------------------------
    def base(self, xi) -> np.ndarray:
        return self.frame.to_world(np.asarray(xi[:2], float))[0]

    def axis_points(self, xi) -> np.ndarray:
        """The robot's axis, sampled every AXIS_STEP from just above the floor to its top."""
        return self.base(xi) + self.axis[:, None] * self.frame.up

    def axis_distance(self, xi) -> float:
        """True distance from the robot's axis to the nearest obstacle (floor excluded)."""
        return float(self.axis_distances(self.base(xi)[None])[0])

    def axis_profile(self, xi) -> tuple[np.ndarray, float]:
        """True distance to the nearest obstacle at each of the axis' heights (`self.axis`), and at
        the camera's height: where a collision touches, and what a barrier read at the camera saw
        of it. Its minimum is `axis_distance` (the same per-point queries, in one call)."""
        pts = np.vstack([self.axis_points(xi), self.camera_pose(xi)[:3, 3]])
        d = self.truth.unsigned_distance(pts)
        return d[:-1], float(d[-1])

    def axis_distances(self, bases: np.ndarray) -> np.ndarray:
        """`axis_distance` of a robot standing at each of the world points `bases` (N, 3) on the
        floor plane: one query for all of them (a floor plan's grid)."""
        pts = np.asarray(bases, float)[:, None, :] + self.axis[None, :, None] * self.frame.up
        return self.truth.unsigned_distance(pts.reshape(-1, 3)).reshape(len(bases), -1).min(axis=1)

    def clearance(self, xi) -> float:
        """True distance from the robot's cylinder to the nearest obstacle (floor excluded);
        negative when they overlap."""
        return self.axis_distance(xi) - self.scenario.robot.radius

    def forward(self, state) -> np.ndarray:
        """The robot's heading as a world vector in the floor plane."""
        th = float(state[2])
        return math.cos(th) * self.frame.e1 + math.sin(th) * self.frame.e2

    def camera_pose(self, state) -> np.ndarray:
        """Camera-to-world (optical: x right, y down, z forward) on the robot's axis."""
        m = self.scenario.camera
        up = self.frame.up
        p = math.radians(m.pitch_deg)
        z = math.cos(p) * self.forward(state) - math.sin(p) * up
        x = np.cross(z, up)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, y, z], 1)
        T[:3, 3] = self.base(state) + m.height * up
        return T

    def check_start_pad(self, memory, half_width: float, length: float, radius: float) -> None:
        """The `seen` barrier takes the start pad, which its camera cannot see, as clear below
        whatever the camera does see there (sim/trial.start_pad): a column of the pad stays
        blocked when the start's frames put returns in it. An obstacle in the pad misleads the
        barrier only where its columns join the robot's through clear ones: h >= 0 keeps the body
        in clear columns, and a body moving through them stays in the clear region it started in,
        so an unseen shelf under a cart's seen rim (walled off by the rim and by unseen ground)
        is never reached. A scenario whose pad holds an obstacle in the robot's region is the
        file's mistake (one line, exit 2). Judged on noiseless frames from the start pose,
        HITS_TO_OCCUPY of them, by the true distance over the robot's axis at the centre of each
        column of that region (8-connected, the larger reading)."""
        import copy

        from rnbf_cli.control.seen import HITS_TO_OCCUPY, in_pad
        from rnbf_cli.errors import ConfigError

        sc = self.scenario
        x, y, th = (float(v) for v in sc.start)
        probe = copy.deepcopy(memory)
        pose = self.camera_pose(sc.start)
        depth = self.renderer.render(pose, sc.camera.intrinsics).depth
        for _ in range(HITS_TO_OCCUPY):
            probe.integrate(depth, pose, sc.camera.intrinsics.K)
        centres = probe.column_centres()
        pad = in_pad(centres, (x, y), (math.cos(th), math.sin(th)), half_width, length, radius)
        pts = centres[pad & probe.region_of((x, y))]
        if len(pts) and self.axis_distances(self.frame.to_world(pts)).min() < probe.cell / math.sqrt(2.0):
            raise ConfigError(
                f"{sc.path}: the {length:.2f} m ahead of the start (a {2 * half_width:.2f} m strip, what "
                "the camera cannot see from there) holds an obstacle the start's frames do not show; the seen "
                "barrier would take that ground as clear (start the robot where that ground is clear)"
            )

    def inside_bounds(self, xy) -> bool:
        lo, hi = self.scene.bounds
        p = self.base(xy)
        return bool(np.all(p >= lo - 1e-6) and np.all(p <= hi + 1e-6))


def check_scenario(world: World) -> None:
    """A start in collision, or a goal inside an obstacle or outside the scene, is the scenario
    file's mistake: one line naming it (exit 2)."""
    from rnbf_cli.errors import ConfigError

    sc = world.scenario
    world.at(0.0)
    if not world.inside_bounds(sc.start[:2]):
        raise ConfigError(f"{sc.path}: start {list(sc.start[:2])} is outside the scene's bounds")
    if world.clearance(sc.start) < 0:
        raise ConfigError(
            f"{sc.path}: start {list(sc.start[:2])} is in collision: the robot's cylinder "
            f"(radius {sc.robot.radius} m) overlaps an obstacle"
        )
    if not world.inside_bounds(sc.goal):
        raise ConfigError(f"{sc.path}: goal {list(sc.goal)} is outside the scene's bounds")
    if world.clearance(sc.goal) < 0:
        raise ConfigError(f"{sc.path}: goal {list(sc.goal)} is inside an obstacle (the robot cannot stand there)")
