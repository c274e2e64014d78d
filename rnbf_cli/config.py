"""Typed configuration: one dataclass per concern, defaults from the paper and iSDF (METHOD.md).

Every field declares its type (the annotation) and, where it has one, its range or choices (the
`spec` metadata). `Config.validate` checks all of them in one place, so a value from a YAML file,
a `--set key=value` or a flag is refused with the same one-line message naming the key and what
it expects. A run's effective config is dumped to `config.yaml` and can be loaded back unchanged.
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from rnbf_cli.errors import ConfigError


def spec(default, *, ge=None, gt=None, le=None, choices=None, length=None):
    """A config field with its accepted range (`ge`/`gt`/`le`, for lists each item) or choices."""
    meta = {"ge": ge, "gt": gt, "le": le, "choices": choices, "length": length}
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class ModelConfig:
    hidden_layers: int = spec(4, ge=1, le=64)
    hidden_dim: int = spec(256, ge=1, le=8192)
    embed_freqs: int = spec(6, ge=0, le=16)  # n: frequencies 2^0..2^n; 2*21*(n+1)+3 = 297 dims for n = 6
    concat_layer: int = spec(2, ge=0)  # 0-based hidden layer that takes the embedding again (the third)
    activation: str = spec("softplus", choices=("softplus", "relu"))  # relu has no useful gradient
    softplus_beta: float = spec(100.0, gt=0)
    scale_input: float = spec(0.04, gt=0)  # RNBF's value; iSDF used 0.0594
    scale_output: float = spec(0.14, gt=0)
    # pe: the paper's positional embedding; grid: a multi-resolution hashed feature grid
    # (sdf/grid.py) whose memory is bounded by grid_levels * grid_features * 2**grid_log2_table floats
    encoding: str = spec("pe", choices=("pe", "grid"))
    grid_levels: int = spec(8, ge=1, le=32)
    grid_features: int = spec(2, ge=1, le=64)
    grid_log2_table: int = spec(17, ge=4, le=26)
    grid_coarse_cell: float = spec(0.5, gt=0)  # metres, the coarsest level's cell
    grid_fine_cell: float = spec(0.02, gt=0)  # metres, the finest level's cell


@dataclass
class SamplingConfig:
    rays_per_frame: int = spec(200, ge=1, le=1_000_000)
    window_latest: int = spec(2, ge=1)  # newest frames always in the window
    window_keyframes: int = spec(3, ge=0)  # keyframes drawn in proportion to their loss
    # iSDF's window also always holds the newest keyframe (besides the newest frames and the
    # drawn ones): the last place the map was extended stays in every step
    window_recent_keyframe: bool = False
    n_strat: int = spec(19, ge=0, le=1000)
    n_surf: int = spec(8, ge=1, le=1000)  # one at the measured depth, the rest at depth + N(0, surf_std)
    surf_std: float = spec(0.1, ge=0)
    min_depth: float = spec(0.07, gt=0)
    max_depth: float = spec(8.0, gt=0)  # depth range limit: farther readings are not supervised
    dist_behind_surf: float = spec(0.1, ge=0)
    clamp_surface: bool = True  # iSDF: surface samples no deeper than depth + dist_behind_surf
    bounds: str = spec("pc", choices=("ray", "normal", "pc"))
    # >0: per window frame, this many more depth points join the `pc` bound's surface points
    # (no samples of their own): a tighter bound, so less room to overestimate in free space
    bound_points: int = spec(0, ge=0, le=1_000_000)
    # >0: every keyframe keeps this many of its depth points, and they join every step's `pc`
    # bound (sdf/surface_cloud.py): surfaces seen from outside the window bound the field too
    bound_keyframe_points: int = spec(0, ge=0, le=100_000)
    # >0: every frame's draw of this many depth points joins a cloud of one averaged point per
    # bound_frame_voxel (memory grows with the observed surface, not the run's length), and it
    # bounds every step in place of the keyframe points above: surfaces seen between keyframes too
    bound_frame_points: int = spec(0, ge=0, le=100_000)
    bound_frame_voxel: float = spec(0.02, gt=0)
    # true: frames the simulated clock skips (they come faster than the updates) still add their
    # draw to that cloud, so its density does not depend on the update rate (OnlineSDF.observe_frame)
    bound_skipped_frames: bool = False
    # >0: each step also trains on this many rays from that cloud (needs bound_frame_points), one
    # per voxel drawn: the whole observed surface is replayed, not only the window's frames
    cloud_rays: int = spec(0, ge=0, le=1_000_000)
    # metres added to each distance to a kept cloud's points (either option above): the nearest of
    # many noisy depth points lies closer than the surface, so without it the bound sits low
    bound_margin: float = spec(0.0, ge=0)
    # >0: each frame-cloud voxel's distance also gets its own margin, this times its readings' mean
    # range squared over the square root of its readings (metres per m^2): depth noise grows with
    # range squared (about 0.0037 for a D435, 0.0015 for a Kinect v1), and averaging shrinks it
    bound_range_margin: float = spec(0.0, ge=0)
    # >0: per frame, this many rays to segmented floor pixels supervise the free space above the
    # floor (bounds: the nearest non-floor surface point). 0: the paper, floor rays dropped.
    floor_free_rays: int = spec(0, ge=0, le=1_000_000)


@dataclass
class LossConfig:
    near_surface: str = spec("huber", choices=("huber", "l1"))
    huber_delta: float = spec(0.05, gt=0)
    # true: the Huber over delta (torch's smooth L1), whose slope past delta is L1's 1, so
    # trunc_weight weighs huber and l1 alike; false: the paper's Huber, whose slope there is delta
    huber_per_delta: bool = False
    trunc_distance: float = spec(0.28327, gt=0)  # bound below which the near-surface loss applies
    trunc_weight: float = spec(5.38344, ge=0)
    free_space_factor: float = spec(5.0, ge=0)  # beta in exp(-beta * s) - 1
    grad_weight: float = spec(0.018, ge=0)
    eik_weight: float = spec(0.268, ge=0)
    eik_apply_dist: float = spec(0.1, ge=0)  # Eikonal only where the bound is at least this


@dataclass
class OptimConfig:
    lr: float = spec(0.0004, gt=0)  # RNBF's value; iSDF used 0.0013
    weight_decay: float = spec(0.012, ge=0)
    grid_lr: float = spec(0.01, gt=0)  # the feature grid's table (no weight decay): it is local, like a map
    # the output layer's learning rate over `lr`: Adam moves each of its 256 weights by about lr a
    # step whatever the gradient's size, so together they move the field's overall level the most.
    # At 0.1 the level's update-to-update jumps stayed (see D6)
    out_lr_scale: float = spec(1.0, gt=0)


@dataclass
class KeyframeConfig:
    test_rays: int = spec(400, ge=1)
    rel_depth_tol: float = spec(0.10, gt=0)
    min_good_fraction: float = spec(0.65, ge=0, le=1)  # a keyframe when fewer rays than this render well
    force_every_s: float = spec(5.0, gt=0)
    iters_first: int = spec(200, ge=1)
    iters_keyframe: int = spec(60, ge=1)
    iters_other: int = spec(10, ge=1)
    render_samples: int = spec(64, ge=1, le=4096)
    # which model renders the test rays: the model as it is ("current"), or iSDF's copy frozen
    # when the frame after a keyframe arrives ("frozen"): far better on office0 at --rate 30 and
    # 100, worse at --rate 10 and on 7-Scenes (see D14)
    test_model: str = spec("current", choices=("frozen", "current"))
    # with "frozen": the copy is taken once the newest keyframe has had this many updates (iSDF
    # trains a keyframe 60 iterations before it); the training model tests until then
    freeze_after: int = spec(0, ge=0)
    # the keyframe store's budget: beyond it the best-learnt keyframe (lowest replay loss) is evicted
    max_memory_mb: float = spec(1024.0, gt=0)


@dataclass
class FloorConfig:
    method: str = spec("geometric", choices=("color", "geometric", "none"))
    up: str = "auto"  # auto | x | y | z | -x | -y | -z | "a b c"
    tolerance: float = spec(0.05, gt=0)  # metres from the plane
    # extra tolerance per squared metre of depth, for sensors whose noise grows as z^2 (about 3
    # sigma of a D435 is 0.011); with it, a pixel that far within the band needs no up normal
    range_tolerance: float = spec(0.0, ge=0)
    normal_cos: float = spec(0.85, ge=0, le=1)  # pixel normals within ~32 deg of up count as floor
    ransac_dist: float = spec(0.02, gt=0)
    ransac_iters: int = spec(500, ge=1)
    max_tilt_deg: float = spec(15.0, ge=0, le=90)  # accepted plane tilt from the up axis
    # HSV range in OpenCV units (H 0-180, S and V 0-255) for the colour segmenter. The default is
    # the RNBF code's Gazebo floor, RGB (202, 204, 205) +- 10; real floors need their own range.
    hsv_low: list[int] = spec([0, 0, 190], ge=0, le=255, length=3)
    hsv_high: list[int] = spec([180, 25, 216], ge=0, le=255, length=3)
    learn_color_frames: int = spec(3, ge=0)  # >0: learn the HSV range from geometric labels of N frames


@dataclass
class TrainConfig:
    method: str = spec("neural", choices=("neural", "tsdf"))  # tsdf: open3d TSDF fusion baseline
    clock: str = spec("simulated", choices=("simulated", "wall", "every-frame"))
    rate: float = spec(10.0, gt=0)  # declared SDF update rate (Hz) for the simulated clock
    max_updates: int = spec(0, ge=0)  # 0 = until the sequence ends
    warmup_iters: int = spec(0, ge=0)  # simulated clock: extra updates on the first frame before time runs
    checkpoint_every: int = spec(100, ge=1)
    checkpoint_every_s: float = spec(60.0, ge=0)  # also checkpoint after this much wall time (0 = never)
    snapshot_every_s: float = spec(0.0, ge=0)  # 0 = no snapshots
    probe_offset: list[float] = spec([0.0, 0.0, 0.0], length=3)  # camera -> robot
    log_every: int = spec(1, ge=1)
    device: str = "auto"
    seed: int = spec(0, ge=0, le=2**63 - 1)
    fast: bool = True  # the fused forward/backward path; False = plain autograd reference
    # highest: float32 matmuls. medium: float32 in and out, bfloat16 products inside (oneDNN on AMX
    # CPUs, cuBLAS on tensor cores; on AVX512-BF16 CPUs without AMX the fast path casts the paper
    # network's operands itself: sdf/fused.bf16_operands), relative error ~3e-3 per product
    matmul_precision: str = spec("highest", choices=("highest", "high", "medium"))
    # >0: the field a run serves (queries, the probe, snapshots, model.pt) is an exponential average
    # of the trained weights, this much of the old average kept per update (0.9: about the last 10
    # updates). The trained weights' level jumps by centimetres from update to update; the average
    # smooths that, lagging the trained weights by ~keep / (1 - keep) updates. 0: the trained weights
    served_average: float = spec(0.0, ge=0, le=0.999)


_TYPE_NAMES = {int: "an integer", float: "a number", bool: "true or false", str: "text"}


def _expected(tp, meta: dict) -> str:
    """What a field accepts, in words: 'an integer >= 1', 'a list of 3 numbers', ..."""
    item = typing.get_args(tp)[0] if typing.get_origin(tp) is list else tp
    words = _TYPE_NAMES[item]
    if meta.get("choices"):
        return "one of " + ", ".join(meta["choices"])
    bounds = [f"{op} {meta[k]}" for k, op in (("ge", ">="), ("gt", ">"), ("le", "<=")) if meta.get(k) is not None]
    if bounds:
        words += " " + " and ".join(bounds)
    if typing.get_origin(tp) is list:
        n = meta.get("length")
        return f"a list of {n or 'some'} items, each {words}"
    return words


FLOAT_TEXT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _scalar(value, tp, meta: dict):
    """The value as type `tp` when it is one (ints are numbers too); None when it is not."""
    if tp is bool:
        return value if isinstance(value, bool) else None
    if isinstance(value, bool):
        return None
    if tp is int:
        return value if isinstance(value, int) else None
    if tp is float:
        if isinstance(value, str) and FLOAT_TEXT.fullmatch(value.strip()):
            value = float(value)  # YAML 1.1 reads 1e-3 (no dot) as text; it is a number to a user
        ok = isinstance(value, (int, float)) and math.isfinite(value)
        return float(value) if ok else None
    if tp is str:
        return value if isinstance(value, str) and (not meta.get("choices") or value in meta["choices"]) else None
    return None


def _in_range(v, meta: dict) -> bool:
    return not (
        (meta.get("ge") is not None and v < meta["ge"])
        or (meta.get("gt") is not None and v <= meta["gt"])
        or (meta.get("le") is not None and v > meta["le"])
    )


def check_value(key: str, value, tp, meta: dict):
    """`value` checked against the field's type and range; returns it normalised (int -> float)."""
    if typing.get_origin(tp) is list:
        item_tp = typing.get_args(tp)[0]
        items = list(value) if isinstance(value, (list, tuple)) else None
        ok = items is not None and (meta.get("length") is None or len(items) == meta["length"])
        out = [_scalar(v, item_tp, meta) for v in items] if ok else []
        if ok and all(v is not None and _in_range(v, meta) for v in out):
            return out
    else:
        out = _scalar(value, tp, meta)
        if out is not None and (tp is str or tp is bool or _in_range(out, meta)):
            return out
    shown = "(empty)" if value is None else repr(value)
    raise ConfigError(f"{key} {shown}: expected {_expected(tp, meta)}")


@dataclass
class Config:
    model: ModelConfig = field(default_factory=ModelConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    keyframes: KeyframeConfig = field(default_factory=KeyframeConfig)
    floor: FloorConfig = field(default_factory=FloorConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def dump(self, path: Path) -> None:
        from rnbf_cli.io import atomic_write_text

        atomic_write_text(path, self.to_yaml())

    def write_file(self, path: Path, force: bool = False) -> None:
        """The config as a user's file (`rnbf dump-config OUT`): an existing file is replaced only
        with --force, and only when it is an rnbf config already (output.output_file)."""
        from rnbf_cli.output import output_file

        with output_file(path, force, kind="config file", accept=is_config_file) as tmp:
            tmp.write_text(self.to_yaml(), errors="surrogateescape")

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> "Config":
        cfg = cls()
        if d is not None and not isinstance(d, dict):
            raise ConfigError(f"a config is a mapping of sections, got {type(d).__name__}")
        for section, values in (d or {}).items():
            if section not in cls.sections():
                raise ConfigError(f"unknown config section '{section}'; known: " + ", ".join(cls.sections()))
            if values is not None and not isinstance(values, dict):
                raise ConfigError(f"config section '{section}' must be a mapping of keys")
            for key, value in (values or {}).items():
                cfg.set(f"{section}.{key}", value)
        cfg.validate()
        return cfg

    @classmethod
    def load(cls, path: Path) -> "Config":
        return cls._read(path)[1]

    @classmethod
    def _read(cls, path: Path) -> tuple[Any, "Config"]:
        """(the file's YAML as parsed, the checked Config it gives); errors name the file."""
        try:
            data = yaml.safe_load(Path(path).read_text())
        except FileNotFoundError:
            raise ConfigError(f"{path}: config file not found") from None
        except (yaml.YAMLError, UnicodeDecodeError) as err:
            raise ConfigError(f"{path}: not valid YAML ({str(err).splitlines()[0]})") from None
        try:
            return data, cls.from_dict(data)
        except ConfigError as err:
            raise ConfigError(f"{path}: {err}") from None

    @classmethod
    def sections(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls)]

    def fields(self):
        """(dotted key, annotation, spec metadata) of every field, in order."""
        for section in self.sections():
            sec = type(getattr(self, section))
            hints = typing.get_type_hints(sec)
            for f in dataclasses.fields(sec):
                yield f"{section}.{f.name}", hints[f.name], dict(f.metadata)

    @classmethod
    def file_values(cls, path: Path) -> dict[str, Any]:
        """{dotted key: checked value} of the keys a YAML config file names (and only those)."""
        named, cfg = cls._read(path)
        checked = cfg.to_dict()
        return {f"{sec}.{k}": checked[sec][k] for sec, vals in (named or {}).items() for k in (vals or {})}

    def set(self, dotted: str, value: Any) -> None:
        """Set one key by name; values are validated together by `validate()` once all are set."""
        section, _, key = dotted.partition(".")
        if section not in self.sections() or key not in {f.name for f in dataclasses.fields(getattr(self, section))}:
            raise ConfigError(f"unknown config key '{dotted}'")
        setattr(getattr(self, section), key, value)

    def validate(self) -> None:
        """Check every field's type and range, then the rules between fields; names the key at fault."""
        for key, tp, meta in self.fields():
            section, _, name = key.partition(".")
            setattr(getattr(self, section), name, check_value(key, getattr(getattr(self, section), name), tp, meta))
        self._check_combinations()

    def _check_combinations(self) -> None:
        from rnbf_cli.geometry.up import parse_up

        m, s, t = self.model, self.sampling, self.train
        if not m.concat_layer < m.hidden_layers:
            raise ConfigError(
                f"model.concat_layer {m.concat_layer}: expected an integer that indexes a hidden "
                f"layer, 0 to {m.hidden_layers - 1} (model.hidden_layers - 1)"
            )
        if not m.grid_fine_cell <= m.grid_coarse_cell:
            raise ConfigError(
                f"model.grid_fine_cell {m.grid_fine_cell}: expected a number at most "
                f"model.grid_coarse_cell ({m.grid_coarse_cell})"
            )
        if s.cloud_rays > 0 and s.bound_frame_points == 0:
            raise ConfigError(
                f"sampling.cloud_rays {s.cloud_rays}: replays the frame cloud, which needs sampling.bound_frame_points > 0"
            )
        if not s.min_depth < s.max_depth:
            raise ConfigError(f"sampling.min_depth {s.min_depth}: expected a number below sampling.max_depth ({s.max_depth})")
        if not (t.device in ("auto", "cpu", "cuda") or (t.device.startswith("cuda:") and t.device[5:].isdigit())):
            raise ConfigError(f"train.device '{t.device}': expected auto, cpu, cuda or cuda:N")
        parse_up(self.floor.up)


def check_flag_values(flags: dict) -> None:
    """What no command can use, refused in one place for every command: a NaN or infinite
    number in any float flag, a negative --seed."""
    for name, value in flags.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"--{name.replace('_', '-')}: expected a finite number, got {value}")
    seed = flags.get("seed")
    if isinstance(seed, int) and not isinstance(seed, bool) and seed < 0:
        raise ConfigError(f"--seed: expected a whole number >= 0, got {seed}")


def parse_set(item: str) -> tuple[str, Any]:
    """'section.key=value' with the value read as YAML (numbers, true/false, [lists])."""
    key, eq, text = item.partition("=")
    if not eq or not key.strip():
        raise ConfigError(f"--set expects section.key=value, got '{item}'")
    try:
        return key.strip(), yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"--set {key.strip()}: value is not valid YAML ({str(err).splitlines()[0]})") from None


def is_config_file(path: Path) -> bool:
    """Whether the file at `path` is an rnbf config: YAML mapping only config sections."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return False
    return isinstance(data, dict) and bool(data) and set(data) <= set(Config.sections())


def build_config(config_file: Path | None, sets: list[str] | None, flags: dict[str, Any], preset: str | None = None) -> Config:
    """Defaults, then the preset (rnbf_cli/presets.py; None: the default one; "bare" lays
    nothing over the defaults, the paper's exact settings), then a --config YAML, then --set
    key=value, then the explicit flags (None: unset)."""
    from rnbf_cli.presets import preset_values

    cfg = Config()
    for dotted, value in preset_values(preset).items():
        cfg.set(dotted, value)
    if config_file:
        for dotted, value in Config.file_values(config_file).items():
            cfg.set(dotted, value)
    for item in sets or []:
        cfg.set(*parse_set(item))
    for dotted, value in flags.items():
        if value is not None:
            cfg.set(dotted, value)
    cfg.validate()
    return cfg
