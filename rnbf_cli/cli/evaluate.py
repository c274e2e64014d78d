"""`rnbf eval`: runs against a ground-truth mesh, side by side."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from rnbf_cli.cli.common import emit_json, handle_errors, progress, stdout


def evaluate(
    runs: List[Path] = typer.Argument(..., help="Run folders from `rnbf train`."),
    gt: Optional[Path] = typer.Option(None, "--gt", help="Ground-truth mesh (default: the dataset's gt_mesh)."),
    out: Path = typer.Option(Path("eval-report"), "--out", "-o", help="Report folder."),
    over_time: bool = typer.Option(False, "--over-time", help="Also evaluate every snapshot."),
    every: int = typer.Option(5, help="Sample the rays of every N-th frame."),
    per_frame: int = typer.Option(400, help="Points per sampled frame."),
    no_mesh: bool = typer.Option(False, "--no-mesh", help="Skip the mesh metrics (faster)."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing report."),
    holdout: Optional[Path] = typer.Option(
        None,
        "--holdout",
        help="Instead, without a mesh: the surface residual at the depth of this dataset's frames the runs did not train on.",
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the metrics as JSON on stdout."),
):
    """Visible-region and volume SDF error, gradient cosine distance, mesh F-score, barrier error;
    or, with --holdout, the surface residual on held-out frames of a real recording."""
    from rnbf_cli.eval.evaluate import evaluate_runs
    from rnbf_cli.eval.residual import residual_report

    with progress() as bar:
        task = bar.add_task("eval", total=len(runs), rate="")
        if holdout is not None:
            report = residual_report(runs, holdout, out, force, on_run=lambda: bar.advance(task))
        else:
            report = evaluate_runs(
                runs,
                gt,
                out,
                over_time=over_time,
                every=every,
                per_frame=per_frame,
                with_mesh=not no_mesh,
                force=force,
                on_run=lambda: bar.advance(task),
            )
    if json_out:
        emit_json(report)
    elif holdout is not None:
        stdout.print(f"report: {report['report']}")
    else:
        from rnbf_cli.eval.report import markdown

        stdout.print(markdown(report["runs"]), markup=False)
        stdout.print(f"report: {report['report']}")


def register(app: typer.Typer) -> None:
    app.command("eval")(handle_errors(evaluate))
