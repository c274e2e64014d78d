"""The evaluation report: metrics.json, a Markdown table of runs side by side, and PNG plots."""

from __future__ import annotations

from pathlib import Path

from rnbf_cli.io import atomic_write_json, atomic_write_text

METRICS_JSON = "metrics.json"
REPORT_MD = "report.md"
REPORT_FILES = (METRICS_JSON, REPORT_MD, "*.png")  # every file a report folder holds (its plots, error maps)
BY_DISTANCE_PNG = "error_by_distance.png"
OVER_TIME_PNG = "error_over_time.png"


def error_map_name(k: int, run: Path) -> str:
    """The k-th run's error map in the report folder ."""
    return f"error_map_{k}_{Path(run).name}.png"


def _cm(v):
    return "-" if v is None else f"{100 * v:.2f}"


def markdown(results: list[dict]) -> str:
    head = (
        "| run | loss | floor | seed | visible L1, observed (cm) | visible L1, whole mesh (cm) | signed (cm) "
        "| over-estimated | grad cos dist | volume L1 (cm) | mesh acc / comp (cm) | F-score @5 cm "
        "| barrier L1 at robot, observed / whole mesh (cm) | train s | memory (MB) |"
    )
    lines = [head, "|" + "|".join(["---"] * (head.count("|") - 1)) + "|"]
    for r in results:
        v, m, b = r["visible"], r.get("mesh") or {}, r.get("barrier") or {}
        lines.append(
            f"| {Path(r['run']).name} | {r['loss']} | {r['floor']} | {r['seed']} | {_cm(v['observed']['l1'])} "
            f"| {_cm(v['whole_mesh']['l1'])} | {_cm(v['observed']['signed'])} "
            f"| {100 * v['observed']['overestimated']:.0f} % | {v['grad_cosine_distance']:.3f} "
            f"| {_cm(r['volume']['l1'])} | {_cm(m.get('accuracy'))} / {_cm(m.get('completion'))} "
            f"| {m.get('f_score', float('nan')):.3f} | {_cm((b.get('observed') or {}).get('value_l1'))} / "
            f"{_cm(b.get('value_l1'))} "
            f"| {r['wall_s'] if r['wall_s'] is not None else '-'} "
            f"| {'-' if not r.get('memory_bytes') else format(r['memory_bytes'] / 1e6, '.1f')} |"
        )
    bins = [
        "",
        "Visible-region L1 (observed surfaces) by true distance, cm:",
        "",
        "| run | "
        + " | ".join(
            f"{b['from']:g}-{'inf' if b['to'] is None else format(b['to'], 'g')} m"
            for b in results[0]["visible"]["observed"]["bins"]
        )
        + " |",
        "|" + "|".join(["---"] * (1 + len(results[0]["visible"]["observed"]["bins"]))) + "|",
    ]
    for r in results:
        bins.append(f"| {Path(r['run']).name} | " + " | ".join(_cm(b["l1"]) for b in r["visible"]["observed"]["bins"]) + " |")
    return "\n".join(lines + bins) + "\n"


def plots(results: list[dict], out: Path) -> list[Path]:
    import numpy as np

    from rnbf_cli.plots import save_png, subplots

    made = []
    fig, ax = subplots(figsize=(7, 4), dpi=110)
    nb = len(results[0]["visible"]["observed"]["bins"])
    w = 0.8 / max(len(results), 1)
    for k, r in enumerate(results):
        vals = [np.nan if b["l1"] is None else 100 * b["l1"] for b in r["visible"]["observed"]["bins"]]
        ax.bar(np.arange(nb) + k * w, vals, w, label=Path(r["run"]).name)
    bins = results[0]["visible"]["observed"]["bins"]
    labels = [f"{b['from']:g}-{'inf' if b['to'] is None else format(b['to'], 'g')}" for b in bins]
    ax.set_xticks(np.arange(nb) + w * (len(results) - 1) / 2, labels)
    ax.set_xlabel("true distance to observed surfaces (m)")
    ax.set_ylabel("mean |SDF error| (cm)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    made.append(save_png(fig, out / BY_DISTANCE_PNG))
    if any(r.get("over_time") for r in results):
        fig, ax = subplots(figsize=(7, 4), dpi=110)
        for r in results:
            s = r.get("over_time") or []
            ax.plot([x["time_s"] for x in s], [100 * x["l1"] for x in s], "o-", label=Path(r["run"]).name)
        ax.set_xlabel("replay time (s)")
        ax.set_ylabel("visible-region L1, observed (cm)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        made.append(save_png(fig, out / OVER_TIME_PNG))
    return made


def write_report(results: list[dict], out: Path, named: Path | None = None) -> dict:
    """metrics.json, report.md and the plots into `out`; the paths returned name the files as
    they will lie in `named` (the report folder, when `out` is its temp folder)."""
    out = Path(out)
    named = Path(named or out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / METRICS_JSON, {"runs": results})
    md = "# Evaluation\n\n" + markdown(results)
    made = [p.name for p in plots(results, out)] + [Path(r["error_map"]).name for r in results if r.get("error_map")]
    md += "\n" + "\n".join(f"![{Path(p).stem}]({p})" for p in made) + "\n"
    atomic_write_text(out / REPORT_MD, md)
    return {"metrics": str(named / METRICS_JSON), "report": str(named / REPORT_MD), "plots": [str(named / p) for p in made]}
