"""The table of a generic sweep: one row per cell, its varied parameters and its headline
numbers (from `rnbf eval` when the spec has a ground truth, else from the run's summary)."""

from __future__ import annotations

from pathlib import Path

from rnbf_cli.io import atomic_write_text
from rnbf_cli.sweep.runner import SweepOutcome

# (column, how to read it from a cell's result, scale, format)
EVAL_COLUMNS = (
    ("visible L1 (cm)", lambda r: r["visible"]["observed"]["l1"], 100, ".2f"),
    ("signed (cm)", lambda r: r["visible"]["observed"]["signed"], 100, ".2f"),
    ("overestimated (%)", lambda r: r["visible"]["observed"]["overestimated"], 100, ".1f"),
    ("grad cos dist", lambda r: r["visible"]["grad_cosine_distance"], 1, ".3f"),
    ("F-score", lambda r: (r.get("mesh") or {})["f_score"], 1, ".3f"),
    ("train s", lambda r: r["wall_s"], 1, ".1f"),
)
RUN_COLUMNS = (
    ("updates", lambda r: r["updates"], 1, "d"),
    ("train s", lambda r: r["wall_s"], 1, ".1f"),
    ("real-time factor", lambda r: r["real_time_factor"], 1, ".2f"),
)


def row_values(result: dict) -> dict:
    """The headline numbers of one cell's result, by column name (None where absent)."""
    is_eval = "runs" in result
    source = result["runs"][0] if is_eval else result
    out = {}
    for name, get, scale, _fmt in EVAL_COLUMNS if is_eval else RUN_COLUMNS:
        try:
            v = get(source)
            out[name] = None if v is None else v * scale
        except (KeyError, TypeError, IndexError):
            out[name] = None
    return out


def describe_executor(d: dict) -> str:
    """Where the cells ran and with how many threads each: CPU results depend on the thread count."""
    where = (
        f"Ray, {d.get('cluster', '')} at {d.get('gcs_address', d.get('address'))}, {d.get('cluster_cpus', '?')} CPUs"
        if d.get("executor") == "ray"
        else f"the local pool, {d.get('jobs')} at a time"
    )
    return f"Ran on {where}; {d.get('threads_per_cell')} torch thread(s) per cell."


def write_report(work: Path, outcome: SweepOutcome, executor: dict | None = None) -> Path:
    recs = outcome.records
    params = list(dict.fromkeys(k for r in recs for k in r.get("params", {})))
    done = [r for r in recs if r.get("status") == "done"]
    columns = EVAL_COLUMNS if done and "runs" in done[0]["result"] else RUN_COLUMNS
    head = ["cell", *params, "status", *(c[0] for c in columns)]
    lines = [
        "# Sweep",
        "",
        f"{outcome.total} cells: {len(done)} done, {len(outcome.failed)} failed in this run, "
        f"{outcome.skipped} were complete before it. Every cell's record: results.json."
        + (f" {describe_executor(executor)}" if executor else ""),
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for r in recs:
        vals = row_values(r["result"]) if r.get("status") == "done" else {}
        cells = [r["name"], *(str(r.get("params", {}).get(p, "")) for p in params), r.get("status", "?")]
        cells += [_fmt(vals.get(name), fmt) for name, _g, _s, fmt in columns]
        lines.append("| " + " | ".join(cells) + " |")
    for r in recs:
        if r.get("status") == "failed":
            lines.append(f"\n- {r['name']} failed (exit {r.get('exit_code')}): {r.get('error')}; log: {r.get('log')}")
    path = Path(work) / "report.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def _fmt(v, fmt: str) -> str:
    if v is None:
        return "-"
    return format(int(v), "d") if fmt == "d" else format(float(v), fmt)
