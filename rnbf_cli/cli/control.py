"""`rnbf cbf-check`: the CBF-QP safety filter replayed against a trained run."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from rnbf_cli.cli.common import emit_json, handle_errors, progress, stdout


def register(app: typer.Typer) -> None:
    @app.command("cbf-check")
    @handle_errors
    def cbf_check(
        run: Path = typer.Argument(..., help="A run folder from `rnbf train`."),
        out: Optional[Path] = typer.Option(None, "--out", "-o", help="Report folder (default RUN/cbf-check)."),
        gt: Optional[Path] = typer.Option(None, "--gt", help="Ground-truth mesh for true distances "
                                          "(default: the dataset's gt_mesh; without one, the final field judges)."),
        field: str = typer.Option("snapshots", "--field", help="snapshots: the SDF learnt by each moment (the "
                                  "run's snapshots) | final: the final SDF throughout."),
        rate: float = typer.Option(20.0, help="Controller rate (Hz)."),
        margin: float = typer.Option(0.25, help="Safety margin (m) subtracted from the SDF."),
        gamma: float = typer.Option(1.0, help="CBF class-K gain: h' >= -gamma h."),
        lookahead: float = typer.Option(0.3, "--lookahead", help="Shifted-unicycle look-ahead a (m)."),
        gain: float = typer.Option(1.0, help="Nominal path-tracking gain (1/s)."),
        v_range: str = typer.Option("-0.5 1.0", "--v-range", help="Linear speed bounds (m/s)."),
        w_range: str = typer.Option("-1.5 1.5", "--w-range", help="Turn rate bounds (rad/s)."),
        up: Optional[str] = typer.Option(None, "--up", help="The plane's normal (default: the run's floor normal, "
                                         "else the guessed up axis): x, -y, 'a b c' ..."),
        fail_below: float = typer.Option(0.05, "--fail-below", help="Exit 5 when the closed-loop robot comes closer "
                                         "than this (m) to the true surface."),
        seed: int = typer.Option(0, help="Seeds numpy and torch; the check itself draws no random numbers."),
        force: bool = typer.Option(False, "--force", help="Overwrite an existing report."),
        json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON on stdout."),
    ):
        """Replay the CBF-QP safety filter along the recorded trajectory, closed loop and at the
        recorded poses; report barrier values, interventions, true clearance and solve times."""
        import numpy as np
        import torch

        from rnbf_cli.cli.common import parse_floats
        from rnbf_cli.control.cbf import CBFConfig
        from rnbf_cli.control.check import plot, recorded_reference, run_check, summarise
        from rnbf_cli.errors import EXIT_CHECK_FAILED, ConfigError, InputError
        from rnbf_cli.fields.neural import Run
        from rnbf_cli.io import atomic_dir
        from rnbf_cli.perception.floor import guess_up, parse_up
        np.random.seed(seed)
        torch.manual_seed(seed)
        if field not in ("snapshots", "final"):
            raise ConfigError(f"--field must be snapshots or final (got '{field}')")
        if rate <= 0 or margin < 0 or gamma <= 0 or lookahead <= 0:
            raise ConfigError("--rate, --gamma and --lookahead must be positive and --margin not negative")
        v_lo, v_hi = parse_floats(v_range, (2,), "--v-range")
        w_lo, w_hi = parse_floats(w_range, (2,), "--w-range")
        if not (v_lo < v_hi and w_lo < w_hi):
            raise ConfigError("--v-range and --w-range need min < max")
        cfg = CBFConfig(a=lookahead, margin=margin, gamma=gamma, v_min=v_lo, v_max=v_hi, w_min=w_lo, w_max=w_hi,
                        rate=rate, gain=gain)
        r = Run(run)
        if r.meta.get("method") == "tsdf":
            raise InputError(f"{run}: a TSDF baseline run has no SDF gradient to filter with; use a neural run")
        ds = r.dataset()
        if len(ds) < 2:
            raise InputError(f"{run}: its dataset has {len(ds)} frame(s); a trajectory needs at least 2")
        from rnbf_cli.config import Config
        offset = Config.load(r.path / "config.yaml").train.probe_offset
        normal = parse_up(up) if up else None
        if normal is None:
            normal = np.asarray(r.floor["normal"], float) if r.floor else guess_up(ds.poses)
        ref = recorded_reference(ds.poses, ds.timestamps, offset, normal)
        final = r.field()
        snaps = r.snapshots if field == "snapshots" else []
        if field == "snapshots" and not snaps:
            raise InputError(f"{run}: the run has no snapshots; train with --snapshot-every S, or pass --field final")
        cache: dict[int, object] = {}

        def field_at(t: float):
            if not snaps:
                return final
            k = r.snapshot_index_at(t)
            k = 0 if k is None else k  # before the first snapshot: the first
            if k not in cache:
                cache.clear()
                cache[k] = r.field(snapshot=k)
            return cache[k]

        from rnbf_cli.eval.gt import run_ground_truth
        mesh = run_ground_truth(r, gt, required=False)
        if mesh is not None:
            truth, truth_name = mesh.full.unsigned_distance, str(mesh.path)
        else:
            truth, truth_name = (lambda p: final.query(p.astype(np.float32))[0]), "final field"
        out = Path(out) if out else r.path / "cbf-check"
        with atomic_dir(out, force) as tmp:
            with progress() as bar:
                task = bar.add_task("cbf-check", total=ref.ticks(rate), rate="")
                rec = run_check(field_at, ref, cfg, truth, progress=lambda: bar.advance(task))
            summary = summarise(rec, cfg, truth_name, fail_below)
            plane = {"origin": ref.frame.origin.tolist(), "e1": ref.frame.e1.tolist(), "e2": ref.frame.e2.tolist()}
            summary |= {"run": str(run), "field": field, "seed": seed, "plane": plane,
                        "files": {"summary": str(out / "cbf_check.json"), "ticks": str(out / "ticks.npz"),
                                  "trajectory_png": str(out / "trajectory.png"), "barrier_png": str(out / "barrier.png")}}
            np.savez(tmp / "ticks.npz", **rec)
            plot(rec, cfg, ref, final, tmp / "trajectory.png", tmp / "barrier.png")
            from rnbf_cli.io import atomic_write_json
            atomic_write_json(tmp / "cbf_check.json", summary)
        if json_out:
            emit_json(summary)
        else:
            rl, cl = summary["recorded"], summary["closed_loop"]
            stdout.print(f"cbf-check {run}: {summary['ticks']} ticks at {rate:g} Hz over {summary['duration_s']:.1f} s, "
                         f"field: {field}, truth: {truth_name}")
            clearance = cl["min_clearance_m"]
            stdout.print(f"  closed loop: min clearance {clearance:.3f} m, min h {cl['min_h']:.3f} m, filter active "
                         f"{cl['interventions'] * 100:.1f} % of ticks, infeasible {cl['infeasible_ticks']}, tracking error "
                         f"mean {cl['tracking_error_mean_m']:.3f} m / max {cl['tracking_error_max_m']:.3f} m")
            stdout.print(f"  recorded poses: min h {rl['min_h']:.3f} m, filter would intervene {rl['would_intervene'] * 100:.1f} "
                         f"% of ticks, {rl['violating_ticks']} ticks outside the CBF condition")
            stdout.print(f"  filter step: median {summary['timing']['filter_step_ms_median']:.3f} ms, p99 "
                         f"{summary['timing']['filter_step_ms_p99']:.3f} ms (up to {summary['timing']['max_rate_hz']:,.0f} Hz)")
            stdout.print(f"  {'PASSED' if summary['passed'] else 'FAILED'}: clearance {'>=' if summary['passed'] else '<'} "
                         f"{fail_below} m; report: {out}")
        if not summary["passed"]:
            raise typer.Exit(EXIT_CHECK_FAILED)
