"""A trial's folder, written at once (temp folder, then rename), `trial.json` its marker:

    trial.json     the trial's figures (sim/trial.py summarise)
    ticks.npz      every controller tick: state, nominal and filtered input, h, clearance, ...
    scene.ply      learned methods in a generated scene: its mesh (the dataset's gt_mesh)
    dataset/       learned methods: the rendered frames as a normalized dataset (gt_mesh: the scene)
    run/           learned methods: a run folder (config, final model, snapshots, floor; for tsdf
                   the fused mesh and voxels), so export-mesh, export-slice, eval and cbf-check
                   work on what the robot learnt
An interrupted trial leaves no folder, so a rerun sees it missing and runs it again.
"""

from __future__ import annotations

import platform
from pathlib import Path

import numpy as np

TRIAL_JSON = "trial.json"
TICKS = "ticks.npz"
SCENE_PLY = "scene.ply"


def write_trial(out: Path, summary: dict, ticks: dict, frames: list, learned, scene, force: bool = False) -> dict:
    """`scene` (sim/scenes.Scene) is the learned trial's ground truth: a generated scene is
    written beside the dataset as scene.ply, a mesh file is named where it lies."""
    from rnbf_cli.io import atomic_write_json
    from rnbf_cli.output import output_dir

    out = Path(out)
    with output_dir(out, force, marker=TRIAL_JSON, kind="simulation trial") as tmp:
        np.savez(tmp / TICKS, **ticks)
        files = {"ticks": str(out / TICKS)}
        if learned is not None and frames:
            from rnbf_cli.sim.scenes import GENERATED

            # a generated scene's mesh beside the dataset, named relative to it: the trial may move
            mesh = Path("..") / SCENE_PLY if scene.name in GENERATED else Path(scene.path).resolve()
            if scene.name in GENERATED:
                from rnbf_cli.thirdparty import open3d

                o3d = open3d()
                o3d.io.write_triangle_mesh(str(tmp / SCENE_PLY), scene.mesh)
            _write_dataset(tmp / "dataset", frames, mesh)
            _write_run(tmp / "run", Path("..") / "dataset", learned, summary)  # relative: the trial may move
            files |= {"dataset": str(out / "dataset"), "run": str(out / "run")}
        summary = summary | {"files": files}
        atomic_write_json(tmp / TRIAL_JSON, summary)
    return summary


def _write_dataset(path: Path, frames: list, scene_mesh: Path | None) -> None:
    from rnbf_cli.dataset.store import write_dataset
    from rnbf_cli.readers.base import DropLog

    extra = {"gt_mesh": str(scene_mesh)} if scene_mesh else {}
    write_dataset(
        iter(frames), path, source="rnbf simulate", source_format="simulation", drops=DropLog(), depth_scale=5000.0, extra=extra
    )


def _write_run(path: Path, dataset: Path, learned, summary: dict) -> None:
    import torch

    from rnbf_cli.runfolder import RunWriter
    from rnbf_cli.version import __version__

    w = RunWriter.create(path, force=False)
    source = f"rnbf simulate: {summary['scenario']} {summary['method']} seed {summary['seed']}"
    if learned.method == "tsdf":  # the fused map, as `rnbf train --method tsdf` writes it
        learned.fusion.save(
            w, {"dataset": str(dataset), "clock": "simulated", "updates": learned.updates, "source": source}, where=source
        )
        return
    sdf, cfg = learned.sdf, learned.sdf.cfg
    w.write_config(cfg)
    index: list[dict] = []
    for snap in learned.snapshots:
        index = w.save_snapshot(
            index,
            {"model": snap["model"], "config": cfg.to_dict(), "time": snap["time"], "update": snap["update"]},
            {"time": round(snap["time"], 6), "update": snap["update"]},
        )
    w.save_model(sdf.state())
    w.write_floor(sdf.floor)
    w.write_meta(
        {
            "rnbf": __version__,
            "method": "neural",
            "torch": torch.__version__,
            "python": platform.python_version(),
            "dataset": str(dataset),
            "device": str(sdf.device),
            "seed": cfg.train.seed,
            "clock": "simulated",
            "rate_hz": cfg.train.rate,
            "up": [float(v) for v in sdf.up],
            "status": "complete",
            "updates": learned.updates,
            "source": source,
        }
    )
