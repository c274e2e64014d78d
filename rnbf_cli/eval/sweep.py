"""The paper's ablation as one sweep: L1 against Huber at several deltas, with and without floor
segmentation, over seeds and noise levels (one dataset per noise level).

Every run is one cell of the sweep runner (`rnbf_cli/sweep/`): an ordinary `rnbf train` and
`rnbf eval`, in WORK/cells/NAME/. The runner runs them on a local pool or on Ray and skips the
cells already complete; WORK/sweep.sh holds the same commands for xargs. The report
aggregates the cells' evaluations.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from rnbf_cli.errors import ConfigError, InputError
from rnbf_cli.eval.report import METRICS_JSON
from rnbf_cli.output import work_dir
from rnbf_cli.sweep.cell import Cell
from rnbf_cli.sweep.runner import WORK_MARKER, Progress, is_earlier_sweep, raise_if_failed, run_sweep, write_results
from rnbf_cli.sweep.script import write_script


@dataclass
class Job:
    name: str
    dataset: Path
    noise: str
    loss: str  # l1 | huber | tsdf
    delta: float | None
    floor: str
    seed: int


def plan(datasets, deltas, floors, seeds, tsdf: bool) -> list[Job]:
    from rnbf_cli.dataset.store import Dataset

    jobs = []
    for ds in datasets:
        noise = (Dataset(ds).manifest.get("noise") or {}).get("name", Path(ds).name)
        for floor in floors:
            for seed in seeds:
                jobs.append(Job(f"{noise}_l1_{floor}_s{seed}", Path(ds), noise, "l1", None, floor, seed))
                for d in deltas:
                    jobs.append(Job(f"{noise}_huber{d:g}_{floor}_s{seed}", Path(ds), noise, "huber", d, floor, seed))
            if tsdf:
                jobs.append(Job(f"{noise}_tsdf_{floor}", Path(ds), noise, "tsdf", None, floor, 0))
    return jobs


def cells(jobs: list[Job], work: Path, gt: Path, extra: list[str], over_time: bool = False) -> list[Cell]:
    """Each job as one cell: `rnbf train` into WORK/cells/NAME/NAME (the run named as the cell, so
    its reports and error maps are too), then `rnbf eval` into WORK/cells/NAME/eval. `extra`
    (the preset and --set overrides) goes to every neural run."""
    out = []
    for j in jobs:
        folder = work / "cells" / j.name
        run = folder / j.name
        train = [str(Path(j.dataset).resolve()), "--out", str(run), "--force", "--seed", str(j.seed), "--floor", j.floor]
        if j.loss == "tsdf":
            train += ["--method", "tsdf"]
        else:
            train += ["--loss", j.loss] + (["--huber-delta", str(j.delta)] if j.delta is not None else []) + extra
        ev = [str(run), "--gt", str(gt), "--out", str(folder / "eval"), "--force"]
        ev += ["--over-time"] if over_time else []
        out.append(
            Cell(
                name=j.name,
                folder=folder,
                steps=(("train", *train), ("eval", *ev)),
                result=f"eval/{METRICS_JSON}",
                params=asdict(j) | {"dataset": str(j.dataset)},
            )
        )
    return out


def aggregate(jobs: list[Job], planned: list[Cell]) -> list[dict]:
    rows = []
    groups: dict[tuple, list] = {}
    for j, c in zip(jobs, planned):
        p = c.folder / c.result
        if not p.exists():
            raise InputError(f"{p}: missing; the sweep's eval step did not finish")
        m = json.loads(p.read_text())["runs"][0]
        groups.setdefault((j.noise, j.floor, j.loss, j.delta), []).append(m)
    for (noise, floor, loss, delta), ms in groups.items():

        def stat(f, ms=ms):
            v = np.array([f(m) for m in ms], float)
            v = v[np.isfinite(v)]
            return {"mean": float(v.mean()) if len(v) else None, "std": float(v.std()) if len(v) else None}

        rows.append(
            {
                "noise": noise,
                "floor": floor,
                "loss": loss if delta is None else f"huber {delta:g}",
                "seeds": len(ms),
                "visible_l1": stat(lambda m: m["visible"]["observed"]["l1"]),
                "visible_l1_whole": stat(lambda m: m["visible"]["whole_mesh"]["l1"]),
                "signed": stat(lambda m: m["visible"]["observed"]["signed"]),
                "grad_cos": stat(lambda m: m["visible"]["grad_cosine_distance"]),
                "f_score": stat(lambda m: (m.get("mesh") or {}).get("f_score", np.nan)),
                "barrier_l1": stat(lambda m: m["barrier"]["value_l1"]),
                "barrier_l1_observed": stat(lambda m: (m["barrier"].get("observed") or {}).get("value_l1", np.nan)),
                "wall_s": stat(lambda m: m["wall_s"] if m["wall_s"] is not None else np.nan),
                "memory_mb": stat(lambda m: (m.get("memory_bytes") or np.nan) / 1e6),
            }
        )
    return rows


def collect_run_reports(planned: list[Cell], out: Path) -> list[str]:
    """Copy each run's own report and plots (error over time, error map) under OUT/runs/."""
    import shutil

    links = []
    for c in planned:
        src = c.folder / "eval"
        dst = out / "runs" / c.name
        dst.mkdir(parents=True, exist_ok=True)
        for f in list(src.glob("*.png")) + [src / "report.md"]:
            if f.exists():
                shutil.copy2(f, dst / f.name)
        links.append(f"- [{c.name}](runs/{c.name}/report.md)")
    return links


def report(rows: list[dict], out: Path, run_links: list[str] | None = None) -> Path:
    from rnbf_cli.io import atomic_write_json, atomic_write_text

    def ms(s, k=100, fmt=".2f"):
        return "-" if s["mean"] is None else f"{k * s['mean']:{fmt}} ± {k * s['std']:{fmt}}"

    lines = [
        "# Huber against L1: the loss ablation",
        "",
        "Means ± standard deviation over seeds. Visible-region L1 is against the observed surfaces (the main "
        "figure; see docs/ARCHITECTURE.md), also against the whole mesh. Lower is better except F-score.",
        "",
        "| noise | floor | near-surface loss | seeds | visible L1 (cm) | whole-mesh L1 (cm) | signed (cm) "
        "| grad cos dist | F-score @5 cm | barrier L1 at robot, observed / whole mesh (cm) | train s | memory (MB) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(rows, key=lambda r: (r["noise"], r["floor"], r["loss"])):
        lines.append(
            f"| {r['noise']} | {r['floor']} | {r['loss']} | {r['seeds']} | {ms(r['visible_l1'])} "
            f"| {ms(r['visible_l1_whole'])} | {ms(r['signed'])} | {ms(r['grad_cos'], 1, '.3f')} "
            f"| {ms(r['f_score'], 1, '.3f')} | {ms(r['barrier_l1_observed'])} / {ms(r['barrier_l1'])} "
            f"| {ms(r['wall_s'], 1, '.0f')} "
            f"| {ms(r['memory_mb'], 1, '.1f')} |"
        )
    lines += ["", "## Which wins where", ""]
    for key in sorted({(r["noise"], r["floor"]) for r in rows}):
        cand = [
            r for r in rows if (r["noise"], r["floor"]) == key and r["loss"] != "tsdf" and r["visible_l1"]["mean"] is not None
        ]
        if len(cand) < 2:
            continue
        cand.sort(key=lambda r: r["visible_l1"]["mean"])
        a, b = cand[0], cand[1]
        gap = b["visible_l1"]["mean"] - a["visible_l1"]["mean"]
        spread = max(a["visible_l1"]["std"], b["visible_l1"]["std"])
        if min(a["seeds"], b["seeds"]) < 2:  # one seed has no spread to judge the gap by
            verdict = f"on {min(a['seeds'], b['seeds'])} seed (no spread to judge by), so not clearly"
        else:
            verdict = "clearly" if gap > 2 * spread else "within the seed spread, so not clearly"
        lines.append(
            f"- {key[0]} noise, floor {key[1]}: **{a['loss']}** has the lowest visible-region error "
            f"({100 * a['visible_l1']['mean']:.2f} cm), {verdict} ahead of {b['loss']} "
            f"({100 * b['visible_l1']['mean']:.2f} cm)."
        )
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "sweep.json", rows)
    _plot(rows, out / "huber_vs_l1.png")
    lines += ["", "![Huber against L1](huber_vs_l1.png)", ""]
    if run_links:
        lines += ["## Each run", "", "Per-run tables, error over time and error maps:", ""] + run_links + [""]
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")
    return out / "report.md"


def _plot(rows, path: Path) -> None:
    from rnbf_cli.plots import save_png, subplots

    rows = sorted(rows, key=lambda r: (r["noise"], r["floor"], r["loss"]))
    labels = [f"{r['noise']}\n{r['floor']}\n{r['loss']}" for r in rows]
    mean = [100 * (r["visible_l1"]["mean"] or np.nan) for r in rows]
    std = [100 * (r["visible_l1"]["std"] or 0) for r in rows]
    fig, ax = subplots(figsize=(max(6, len(rows) * 0.9), 4), dpi=110)
    ax.bar(
        range(len(rows)),
        mean,
        yerr=std,
        capsize=3,
        color=["tab:gray" if r["loss"] == "tsdf" else "tab:blue" if r["loss"] == "l1" else "tab:orange" for r in rows],
    )
    ax.set_xticks(range(len(rows)), labels, fontsize=7)
    ax.set_ylabel("visible-region L1, observed (cm)")
    fig.tight_layout()
    save_png(fig, path)


FLOOR_CHOICES = {"on": ["geometric"], "off": ["none"], "both": ["geometric", "none"]}


@dataclass
class LossSweep:
    """The ablation `rnbf compare-losses` runs: datasets x floors x (L1 + Huber deltas) x seeds."""

    datasets: list[Path]
    gt: Path
    work: Path = Path("sweep-work")
    report_dir: Path | None = None  # default WORK/report
    deltas: list[float] = field(default_factory=lambda: [0.01, 0.05, 0.1])
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    floor: str = "both"  # on | off | both
    tsdf: bool = False
    sets: list[str] = field(default_factory=list)  # config overrides for every neural run
    over_time: bool = False
    # the starting config of every neural run: the paper's exact settings, since the sweep tests
    # the paper's claim (`rnbf train`'s default preset changes its losses: the Huber over delta)
    preset: str = "bare"

    def validate(self) -> None:
        from rnbf_cli.dataset.store import MANIFEST
        from rnbf_cli.presets import preset_values

        preset_values(self.preset)  # an unknown one: one line naming the known
        if self.floor not in FLOOR_CHOICES:
            raise ConfigError(f"--floor must be on, off or both (got '{self.floor}')")
        if any(not d > 0 for d in self.deltas):
            raise ConfigError(f"--deltas must be > 0 (got {self.deltas})")
        if not self.seeds:
            raise ConfigError("--seeds must name at least one seed")
        for ds in self.datasets:
            if not (Path(ds) / MANIFEST).exists():
                raise InputError(f"{ds}: not an rnbf dataset (no {MANIFEST})")

    @property
    def report_path(self) -> Path:
        return (self.report_dir or self.work / "report").resolve()

    def report_args(self) -> list[str]:
        """`rnbf compare-losses ... --report-only` for this sweep, every path absolute: what
        WORK/sweep.sh runs last, from wherever it is started."""
        args = [
            "compare-losses",
            *(str(Path(d).resolve()) for d in self.datasets),
            "--gt",
            str(Path(self.gt).resolve()),
            "--work",
            str(self.work.resolve()),
            "--report",
            str(self.report_path),
            "--deltas",
            " ".join(f"{d:g}" for d in self.deltas),
            "--seeds",
            " ".join(map(str, self.seeds)),
            "--floor",
            self.floor,
            "--preset",
            self.preset,
            "--report-only",
        ]
        args += [a for s in self.sets for a in ("--set", s)]
        return args + (["--tsdf"] if self.tsdf else []) + (["--over-time"] if self.over_time else [])

    def plan(self) -> tuple[list[Job], list[Cell]]:
        js = plan(self.datasets, self.deltas, FLOOR_CHOICES[self.floor], self.seeds, self.tsdf)
        extra = ["--preset", self.preset] + [a for s in self.sets for a in ("--set", s)]
        return js, cells(js, self.work.resolve(), Path(self.gt).resolve(), extra, self.over_time)


def compare_losses(
    sw: LossSweep, executor, *, script_only: bool = False, report_only: bool = False, on_progress: Progress | None = None
) -> dict:
    """Plan the sweep, write WORK/sweep.sh (which ends with the report-only command), run its cells on
    `executor` unless `script_only` (complete cells are skipped), and aggregate the report;
    `report_only` only aggregates what WORK holds."""
    sw.validate()
    with work_dir(sw.work, False, marker=WORK_MARKER, kind="sweep folder", inputs=(*sw.datasets, sw.gt), adopt=is_earlier_sweep):
        return _compare(sw, executor, script_only, report_only, on_progress)


def _compare(sw: LossSweep, executor, script_only: bool, report_only: bool, on_progress: Progress | None) -> dict:
    js, planned = sw.plan()
    out = {"runs": len(js), "script": None, "report": None, "sweep": None}
    if not report_only:
        threads = getattr(executor, "threads", None) or getattr(executor, "cpus_per_task", 1)
        out["script"] = str(write_script(sw.work, planned, threads, sw.report_args()))
        if script_only:
            return out
        outcome = run_sweep(planned, executor, on_progress)
        write_results(sw.work, outcome, executor)
        out["sweep"] = outcome.summary()
        raise_if_failed(outcome)
    rep = sw.report_path
    out["report"] = str(report(aggregate(js, planned), rep, collect_run_reports(planned, rep)))
    return out
