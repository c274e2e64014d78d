"""Where a run overestimates: `rnbf eval`'s danger figure (the share of points 0.2-1 m from the
observed surfaces whose SDF is too large by more than 5 cm) broken down by the section of the
clip whose rays the points lie on, beside the same share for the run's frame cloud (the `pc`
bound's nearest-point distance, when the run kept one: `sampling.bound_frame_points`).

A field over where its bound is not has drifted up where no later step samples; a bound over
too says the cloud misses a surface. Repository tooling, not part of the installed package:

    python benchmarks/experiments/overestimation.py RUN [RUN ...] --gt MESH [--sections 6]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from rnbf_cli.eval.evaluate import visible_samples
from rnbf_cli.eval.gt import run_ground_truth
from rnbf_cli.eval.metrics import danger_band, overestimated_share
from rnbf_cli.fields.run import Run
from rnbf_cli.runfolder import load_torch_file

EVERY, PER_FRAME = 5, 400  # as `rnbf eval` scores


def cloud_distance(run: Run, pts: np.ndarray) -> np.ndarray | None:
    """Distance from each point to the run's final frame cloud (None when it kept none)."""
    import torch

    from rnbf_cli.sdf.surface_cloud import FrameCloud

    state = load_torch_file(run.checkpoint_file, "checkpoint").get("frame_cloud")
    if state is None or not state["keys"].numel():
        return None
    cloud = FrameCloud(0, 0, None, 1.0)
    cloud.load_state(state)
    return cloud.nearest(torch.from_numpy(pts.astype(np.float32)))[0].numpy()


def breakdown(path: Path, gt_path: Path, sections: int) -> dict:
    run = Run(path)
    ds = run.dataset()
    frames = np.arange(len(ds))
    pts, true, _, _, _ = visible_samples(run_ground_truth(run, gt_path), ds, frames, EVERY, PER_FRAME)
    if len(pts) != len(frames[::EVERY]) * PER_FRAME:
        raise SystemExit(f"{path}: a scored frame has no valid depth; sections would be misaligned")
    source = np.repeat(frames[::EVERY], PER_FRAME)
    band = danger_band(true)
    sdf = run.field().query(pts)[0]
    bound = cloud_distance(run, pts)
    edges = np.linspace(0, len(frames), sections + 1).astype(int)
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        k = band & (source >= lo) & (source < hi)
        rows.append(
            {
                "frames": f"{lo}-{hi - 1}",
                "field": overestimated_share(sdf, true, k),
                "bound": None if bound is None else overestimated_share(bound, true, k & (true > 0)),
            }
        )
    return {
        "run": path.name,
        "field": overestimated_share(sdf, true, band),
        "bound": None if bound is None else overestimated_share(bound, true, band & (true > 0)),
        "sections": rows,
    }


def markdown(results: list[dict]) -> str:
    def pct(v):
        return "" if v is None else f"{100 * v:.1f}"

    head = [r["frames"] for r in results[0]["sections"]]
    lines = ["| run | all | " + " | ".join(f"frames {h}" for h in head) + " |", "|---" * (len(head) + 2) + "|"]
    for r in results:
        lines.append(f"| {r['run']} field | {pct(r['field'])} | " + " | ".join(pct(s["field"]) for s in r["sections"]) + " |")
        if r["bound"] is not None:
            lines.append(
                f"| {r['run']} frame-cloud bound | {pct(r['bound'])} | "
                + " | ".join(pct(s["bound"]) for s in r["sections"])
                + " |"
            )
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--gt", type=Path, required=True, help="the ground-truth mesh")
    ap.add_argument("--sections", type=int, default=6)
    args = ap.parse_args(argv)
    print(markdown([breakdown(r, args.gt, args.sections) for r in args.runs]))


if __name__ == "__main__":
    main(sys.argv[1:])
