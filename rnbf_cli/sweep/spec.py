"""`rnbf sweep SPEC.yaml`: a grid of config overrides over datasets and seeds, as cells.

A spec (paths relative to the spec file):

    datasets: [runs/office_d435]        # rnbf datasets
    gt: ../shared/data/replica-office0/mesh.ply   # optional: each run is also evaluated
    seeds: [0, 1, 2]
    set: {train.rate: 10}               # overrides for every cell
    grid:                               # every combination is a cell
      loss.near_surface: [l1, huber]
      loss.huber_delta: [0.02, 0.05]
    train: [--clock, simulated]         # extra flags for every `rnbf train`
    eval: [--no-mesh]                   # extra flags for every `rnbf eval`

Each cell is `rnbf train` into WORK/cells/NAME/NAME (the run named as the cell), then, with a
gt, `rnbf eval` into WORK/cells/NAME/eval.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass, field
from pathlib import Path

from rnbf_cli.errors import ConfigError, InputError
from rnbf_cli.runfolder import RUN_JSON
from rnbf_cli.sweep.cell import Cell

SPEC_KEYS = ("datasets", "gt", "seeds", "set", "grid", "train", "eval")
EVAL = "eval"


@dataclass
class SweepSpec:
    datasets: list[Path]
    gt: Path | None = None
    seeds: list[int] = field(default_factory=lambda: [0])
    sets: dict = field(default_factory=dict)
    grid: dict = field(default_factory=dict)
    train_args: list[str] = field(default_factory=list)
    eval_args: list[str] = field(default_factory=list)

    @classmethod
    def load(cls, path: Path) -> "SweepSpec":
        import yaml

        path = Path(path)
        try:
            raw = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as e:
            raise ConfigError(f"{path}: cannot read the sweep spec: {str(e).splitlines()[0]}") from None
        except UnicodeDecodeError:
            raise ConfigError(f"{path}: not a text file (a sweep spec is YAML)") from None
        if not isinstance(raw, dict):
            raise ConfigError(f"{path}: a sweep spec is a mapping with {', '.join(SPEC_KEYS)}")
        unknown = sorted(set(raw) - set(SPEC_KEYS))
        if unknown:
            raise ConfigError(f"{path}: unknown key '{unknown[0]}' (known: {', '.join(SPEC_KEYS)})")
        base = path.resolve().parent
        spec = cls(
            datasets=[_under(base, d) for d in _list(raw, "datasets", path)],
            gt=_under(base, raw["gt"]) if raw.get("gt") else None,
            seeds=[_int(s, path) for s in _list(raw, "seeds", path, default=[0])],
            sets=_mapping(raw, "set", path),
            grid=_mapping(raw, "grid", path),
            train_args=[str(a) for a in _list(raw, "train", path, default=[])],
            eval_args=[str(a) for a in _list(raw, "eval", path, default=[])],
        )
        spec.validate(path)
        return spec

    def validate(self, where: Path) -> None:
        from rnbf_cli.config import Config
        from rnbf_cli.dataset.store import MANIFEST

        if not self.datasets:
            raise ConfigError(f"{where}: 'datasets' names no dataset")
        for ds in self.datasets:
            if not (ds / MANIFEST).exists():
                raise InputError(f"{where}: {ds} is not an rnbf dataset (no {MANIFEST})")
        if self.gt is not None and not self.gt.is_file():
            raise InputError(f"{where}: gt {self.gt} does not exist")
        for key, values in self.grid.items():
            if not isinstance(values, list) or not values:
                raise ConfigError(f"{where}: grid '{key}' must list at least one value")
        for overrides in self.combinations():
            cfg = Config()
            try:
                for key, value in overrides.items():
                    cfg.set(key, value)
                cfg.validate()  # names the key and what it expected
            except ConfigError as e:
                raise ConfigError(f"{where}: {e}") from None

    def combinations(self) -> list[dict]:
        keys = list(self.grid)
        return [{**self.sets, **dict(zip(keys, vals))} for vals in itertools.product(*self.grid.values())]

    def cells(self, work: Path) -> list[Cell]:
        work = Path(work).resolve()
        cells = []
        for ds, over, seed in itertools.product(self.datasets, self.combinations(), self.seeds):
            varied = {k: over[k] for k in self.grid}
            name = cell_name([ds.name, *(f"{k.split('.')[-1]}-{v}" for k, v in varied.items()), f"s{seed}"])
            folder = work / "cells" / name
            train = [
                "train",
                str(ds),
                "--out",
                str(folder / name),
                "--force",
                "--seed",
                str(seed),
                *(a for k, v in over.items() for a in ("--set", f"{k}={v}")),
                *self.train_args,
            ]
            steps = [tuple(train)]
            if self.gt is not None:
                steps.append(
                    ("eval", str(folder / name), "--gt", str(self.gt), "--out", str(folder / EVAL), "--force", *self.eval_args)
                )
            cells.append(
                Cell(
                    name=name,
                    folder=folder,
                    steps=tuple(steps),
                    result=f"{EVAL}/metrics.json" if self.gt else f"{name}/{RUN_JSON}",
                    params={"dataset": ds.name, **varied, "seed": seed},
                )
            )
        return cells


def cell_name(parts) -> str:
    """A cell's folder name from its parameters: only letters, digits and . _ -, never starting
    with a dot (output.safe_name), so it can never leave WORK/cells."""
    from rnbf_cli.output import safe_name

    name = re.sub(r"[^A-Za-z0-9._-]+", "_", "__".join(map(str, parts)))
    return safe_name(re.sub(r"^\.+", "_", name)[:128], "cell name", "the sweep")


def _under(base: Path, p) -> Path:
    p = Path(str(p)).expanduser()
    return p if p.is_absolute() else (base / p).resolve()


def _list(raw: dict, key: str, where: Path, default=None) -> list:
    v = raw.get(key, default)
    if v is None:
        raise ConfigError(f"{where}: '{key}' is required")
    return v if isinstance(v, list) else [v]


def _mapping(raw: dict, key: str, where: Path) -> dict:
    v = raw.get(key) or {}
    if not isinstance(v, dict):
        raise ConfigError(f"{where}: '{key}' must map config keys (section.key) to values")
    return {str(k): v for k, v in v.items()}


def _int(v, where: Path) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(f"{where}: seeds must be integers (got {v!r})")
    return v
