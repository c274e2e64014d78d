"""A figure drawn from a Rerun recording of a run, for the README where the viewer cannot
start headless: the camera image with its floor mask, the SDF slice, the camera path with its
keyframes, and the losses and probe over time, all read back from the .rrd through rerun.chunk.

    python scripts/rerun_figure.py RUN/run.rrd OUT.png [--at SECONDS]
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np


def read(rrd: Path) -> dict:
    """entity -> list of rows {replay s, update, component: value}."""
    import pyarrow as pa
    import pyarrow.compute as pc
    from rerun.chunk import RrdReader

    rows = defaultdict(list)
    for chunk in RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        cols = {n: batch.column(n) for n in batch.schema.names if ":" in n or n == "update"}
        if "replay" in batch.schema.names:
            cols["t"] = pc.divide(batch.column("replay").cast(pa.int64()).cast(pa.float64()), 1e9)
        rows[chunk.entity_path] += pa.table(cols).to_pylist() if cols else []
    for entity in rows.values():
        for r in entity:
            r.setdefault("t", None)
    return rows


def image(row: dict, key: str) -> np.ndarray:
    fmt = row[f"{key}:format"][0]
    buf = np.asarray(row[f"{key}:buffer"][0], np.uint8)
    return buf.reshape(fmt["height"], fmt["width"], -1).squeeze()


def nearest(rows: list[dict], t: float) -> dict:
    timed = [r for r in rows if r["t"] is not None]
    return min(timed, key=lambda r: abs(r["t"] - t))


def series(rows: list[dict], key="Scalars:scalars", index="t"):
    pts = sorted((r[index], r[key][0]) for r in rows if r.get(key) and r.get(index) is not None)
    return np.array(pts).T if pts else np.zeros((2, 0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--at", type=float, default=None, help="replay time of the image panels (default: the middle)")
    a = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read(a.rrd)
    cams = [r for r in rows["/world/camera"] if r.get("Transform3D:translation")]
    t_end = max(r["t"] for r in rows["/world/camera"] if r["t"] is not None)
    at = t_end / 2 if a.at is None else a.at
    rgb_row = nearest([r for r in rows["/world/camera/image/rgb"] if r.get("Image:buffer")], at)
    floor_rows = [r for r in rows["/world/camera/image/floor"] if r.get("SegmentationImage:buffer")]
    slice_rows = [r for r in rows["/field/slice"] if r.get("Image:buffer")]
    fig, ax = plt.subplots(2, 3, figsize=(13, 7.5), dpi=110)
    rgb = image(rgb_row, "Image")
    ax[0, 0].imshow(rgb)
    if floor_rows:
        mask = image(nearest(floor_rows, rgb_row["t"]), "SegmentationImage")
        from matplotlib.colors import ListedColormap

        ax[0, 0].imshow(np.ma.masked_where(mask == 0, mask), cmap=ListedColormap(["magenta"]), alpha=0.45)
    ax[0, 0].set_title(f"world/camera/image/rgb + floor mask (magenta), t = {rgb_row['t']:.1f} s", fontsize=9)
    if slice_rows:
        s = nearest(slice_rows, at)
        ax[0, 1].imshow(image(s, "Image"))
        ax[0, 1].set_title(f"field/slice (zero level black), t = {s['t']:.1f} s")
    _path_panel(ax[0, 2], rows)
    for term in ("total", "near_surface", "free_space", "eikonal", "gradient"):
        u, v = series(rows[f"/losses/{term}"], index="update")
        ax[1, 0].semilogy(u, v, label=term, lw=1)
    ax[1, 0].set_xlabel("update")
    ax[1, 0].set_title("losses/* per update")
    ax[1, 0].legend(fontsize=7)
    t, v = series(rows["/probe/robot_sdf"])
    ax[1, 1].plot(t, v, lw=1, color="tab:purple")
    ax[1, 1].set_xlabel("replay (s)")
    ax[1, 1].set_title("probe/robot_sdf (m)")
    t, v = series(rows["/check/h"]) if "/check/h" in rows else (None, None)
    if t is not None:
        ax[1, 2].plot(t, v, lw=1, label="h")
        tt, tv = series(rows["/check/true_clearance"])
        ax[1, 2].plot(tt, tv, lw=1, label="true clearance")
        ax[1, 2].set_xlabel("replay (s)")
        ax[1, 2].legend(fontsize=7)
        ax[1, 2].set_title("check/h, check/true_clearance (m)")
    else:
        u, v = series(rows["/timing/step_ms"], index="update")
        ax[1, 2].plot(u, v, lw=1, color="tab:gray")
        ax[1, 2].set_xlabel("update")
        ax[1, 2].set_title("timing/step_ms")
    for x in ax[0, :2]:
        x.axis("off")
    fig.suptitle(f"{a.rrd}: {len(cams)} camera poses, drawn from the Rerun recording")
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out)


def _path_panel(ax, rows) -> None:
    pos = np.array([r["Transform3D:translation"][0] for r in rows["/world/camera"] if r.get("Transform3D:translation")])
    ax.plot(pos[:, 0], pos[:, 1], "-", color="tab:blue", lw=1, label="camera (world/camera)")
    kf = [r["Points3D:positions"] for r in rows.get("/world/keyframes", []) if r.get("Points3D:positions")]
    if kf:
        k = np.array(kf[-1])
        ax.plot(k[:, 0], k[:, 1], "o", color="orange", label="world/keyframes")
    robot = [r["Arrows3D:origins"][0] for r in rows.get("/world/robot", []) if r.get("Arrows3D:origins")]
    if robot:
        r = np.array(robot)
        ax.plot(r[:, 0], r[:, 1], "-", color="tab:red", lw=1, label="world/robot (cbf-check)")
    ax.set_aspect("equal")
    ax.legend(fontsize=7)
    ax.set_title("top-down: x, y (m)")


if __name__ == "__main__":
    main()
