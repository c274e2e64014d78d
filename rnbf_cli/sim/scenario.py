"""A scenario file: the scene, the start and the goal, the robot and its camera.

    name: ward-column
    scene: hospital            # a generated scene (sim/scenes.py) or a mesh path, relative to this file
    up: z                      # the scene's up axis (mesh files)
    floor_height: -1.13        # optional: found from the mesh when absent
    start: [-5.0, 0.0, 0.0]    # x, y (metres, in the floor plane), heading (degrees)
    goal: [6.0, 0.0]
    goal_tolerance: 0.3        # metres
    timeout_s: 60
    wait_s: 2.0                # the robot holds still while the first SDF updates arrive
    robot: {radius: 0.3, height: 1.2}
    camera: {height: 1.1, pitch_deg: 15, width: 128, height_px: 80, hfov_deg: 87, vfov_deg: 58, rate: 10}
    events:                    # optional: a quasi-static change, an object appearing (or leaving)
      - {at_s: 8.0, add_box: [[2.0, -0.4, 0.0], [2.6, 0.4, 0.9]]}

Plane coordinates are those of `control.plane.PlanarFrame.from_up(up, floor point)`: for a z-up
scene, x and y are the world's. Every problem names the file and the key (exit 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rnbf_cli.errors import ConfigError
from rnbf_cli.geometry.camera import Intrinsics


@dataclass(frozen=True)
class Robot:
    radius: float = 0.3  # a Fetch base is about 0.28 m
    height: float = 1.2
    a: float = 0.3  # look-ahead of the controlled point, which is the body's axis
    speed: float = 0.5  # the nominal controller's forward speed (the paper's)


@dataclass(frozen=True)
class CameraMount:
    """A forward camera on the robot's axis; defaults like a Fetch head camera, D435 field of view."""

    height: float = 1.1
    pitch_deg: float = 15.0  # downward
    width: int = 128
    height_px: int = 80
    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    rate: float = 10.0  # frames per second

    @property
    def blind_range(self) -> float:
        """How far ahead of the robot's axis the camera first sees the floor."""
        return self.height / math.tan(math.radians(min(self.pitch_deg + self.vfov_deg / 2, 89.0)))

    @property
    def intrinsics(self) -> Intrinsics:
        fx = 0.5 * self.width / math.tan(math.radians(self.hfov_deg) / 2)
        fy = 0.5 * self.height_px / math.tan(math.radians(self.vfov_deg) / 2)
        return Intrinsics(self.width, self.height_px, fx, fy, (self.width - 1) / 2, (self.height_px - 1) / 2)


@dataclass(frozen=True)
class Event:
    at_s: float
    add_box: tuple | None = None  # ((x0, y0, z0), (x1, y1, z1)) world corners
    remove_box: tuple | None = None  # a box added earlier, by its corners


@dataclass(frozen=True)
class Scenario:
    name: str
    path: Path
    scene: str
    up: tuple = (0.0, 0.0, 1.0)
    floor_height: float | None = None
    start: tuple = (0.0, 0.0, 0.0)  # x, y, heading in radians
    goal: tuple = (1.0, 0.0)
    goal_tolerance: float = 0.3
    timeout_s: float = 60.0
    wait_s: float = 2.0
    robot: Robot = field(default_factory=Robot)
    camera: CameraMount = field(default_factory=CameraMount)
    events: tuple = ()


TOP_KEYS = {
    "name",
    "scene",
    "up",
    "floor_height",
    "start",
    "goal",
    "goal_tolerance",
    "timeout_s",
    "wait_s",
    "robot",
    "camera",
    "events",
}


def _read_yaml(path: Path):
    import yaml

    try:
        return yaml.safe_load(path.read_text())
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the scenario ({err.strerror or err})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (a scenario is YAML)") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML ({str(err).splitlines()[0]})") from None


def _check_robot_and_camera(path: Path, sc: Scenario) -> None:
    c = sc.camera
    if not (
        8 <= c.width <= 1280 and 8 <= c.height_px <= 1024 and 10 <= c.hfov_deg < 170 and 10 <= c.vfov_deg < 170 and c.rate > 0
    ):
        raise ConfigError(f"{path}: camera: sides 8-1280 px, fields of view 10-170 deg and a positive rate")
    if not 0 < c.height < 10:
        raise ConfigError(f"{path}: camera.height: {c.height} m; the camera must be above the floor (0-10 m)")
    if not (sc.robot.radius > 0 and sc.robot.height > 0 and sc.robot.a > 0 and sc.robot.speed > 0):
        raise ConfigError(f"{path}: robot: radius, height, a and speed must be positive")


def load_scenario(path: Path) -> Scenario:
    path = Path(path)
    d = _read_yaml(path)
    if not isinstance(d, dict):
        raise ConfigError(f"{path}: a scenario is a mapping of keys (name, scene, start, goal, ...)")
    bad = sorted(set(d) - TOP_KEYS)
    if bad:
        raise ConfigError(f"{path}: unknown key '{bad[0]}' (known: {', '.join(sorted(TOP_KEYS))})")
    for key in ("scene", "start", "goal"):
        if key not in d:
            raise ConfigError(f"{path}: the scenario needs '{key}'")
    scene = str(d["scene"])
    from rnbf_cli.sim.scenes import GENERATED

    if scene not in GENERATED:
        scene = str((path.parent / scene).resolve()) if not Path(scene).is_absolute() else scene
    start = _numbers(path, "start", d["start"], 3)
    goal = _numbers(path, "goal", d["goal"], 2)
    from rnbf_cli.geometry.up import parse_up

    try:
        up = tuple(float(v) for v in parse_up(str(d.get("up", "z"))))
    except (ConfigError, TypeError, ValueError):
        raise ConfigError(f"{path}: up: expected x, y, z, -x, -y, -z or three numbers") from None
    events = d.get("events") or []
    if not isinstance(events, list):
        raise ConfigError(f"{path}: events: expected a list of {{at_s: T, add_box: ...}} entries, got {events!r}")
    from rnbf_cli.output import safe_name

    name = safe_name(d["name"] if "name" in d else path.stem, "name", str(path))  # a folder of SIM/trials
    sc = Scenario(
        name=name,
        path=path,
        scene=scene,
        up=up,
        floor_height=None if d.get("floor_height") is None else _number(path, "floor_height", d["floor_height"]),
        start=(start[0], start[1], math.radians(start[2])),
        goal=tuple(goal),
        goal_tolerance=_number(path, "goal_tolerance", d.get("goal_tolerance", 0.3), lo=0.01),
        timeout_s=_number(path, "timeout_s", d.get("timeout_s", 60.0), lo=0.1, hi=3600),
        wait_s=_number(path, "wait_s", d.get("wait_s", 2.0), lo=0.0, hi=600),
        robot=_section(path, "robot", d.get("robot"), Robot),
        camera=_section(path, "camera", d.get("camera"), CameraMount),
        events=tuple(_event(path, i, e) for i, e in enumerate(events)),
    )
    _check_robot_and_camera(path, sc)
    return sc


def _number(path, key, value, lo=-math.inf, hi=math.inf) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{path}: {key}: expected a number, got {value!r}") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ConfigError(f"{path}: {key}: {v} is out of range [{lo}, {hi}]")
    return v


def _numbers(path, key, value, n: int) -> list[float]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ConfigError(f"{path}: {key}: expected a list of {n} numbers, got {value!r}")
    return [_number(path, key, v) for v in value]


def _section(path, key, value, cls):
    if value is None:
        return cls()
    if not isinstance(value, dict):
        raise ConfigError(f"{path}: {key}: expected a mapping")
    known = set(cls.__dataclass_fields__)
    bad = sorted(set(value) - known)
    if bad:
        raise ConfigError(f"{path}: {key}.{bad[0]}: unknown (known: {', '.join(sorted(known))})")
    kinds = {k: type(getattr(cls(), k)) for k in known}
    out = {}
    for k, v in value.items():
        n = _number(path, f"{key}.{k}", v)
        if kinds[k] is int and n != int(n):
            raise ConfigError(f"{path}: {key}.{k}: expected a whole number, got {v!r}")
        out[k] = int(n) if kinds[k] is int else n
    return cls(**out)


def _event(path, i, e) -> Event:
    where = f"events[{i}]"
    if not isinstance(e, dict) or "at_s" not in e or not ({"add_box", "remove_box"} & set(e)):
        raise ConfigError(f"{path}: {where}: expected {{at_s: T, add_box: [[x0,y0,z0],[x1,y1,z1]]}} or remove_box")
    boxes = {}
    for k in ("add_box", "remove_box"):
        if k in e:
            v = e[k]
            if not isinstance(v, (list, tuple)) or len(v) != 2:
                raise ConfigError(f"{path}: {where}.{k}: expected two corners [[x0,y0,z0],[x1,y1,z1]]")
            lo, hi = (tuple(_numbers(path, f"{where}.{k}", c, 3)) for c in v)
            if not all(a < b for a, b in zip(lo, hi)):
                raise ConfigError(f"{path}: {where}.{k}: the first corner must be below the second on every axis")
            boxes[k] = (lo, hi)
    return Event(_number(path, f"{where}.at_s", e["at_s"], lo=0.0), boxes.get("add_box"), boxes.get("remove_box"))


def plane_of(scene) -> "object":
    """The robot's plane: through the floor, normal to the scene's up axis."""
    from rnbf_cli.control.plane import PlanarFrame

    return PlanarFrame.from_up(scene.up, scene.floor * np.asarray(scene.up, float))
