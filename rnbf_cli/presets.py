"""Named starting configs: `--preset paper` (the default: the paper's network and losses),
`--preset fast` (a multi-resolution feature grid with a small MLP, sdf/grid.py) and `--preset
bare` (nothing laid over the defaults: the paper's exact settings). A preset is a
set of config keys laid over the defaults, under any --config file, --set and flag
(config.build_config). `fast` has the lower error at every rate on office0 at a fifth of the
time per update, but it is not the default: the paper preset overestimates less once trained,
has the lower 7-Scenes residual, and on the shipped fixture its field stays positive along the
recorded path where the grid's dips below zero in places no frame had looked yet (both pass the
fixture's causal `cbf-check`: BENCHMARKS.md, "The first snapshot"). The bare defaults (`Config()`, `--preset
bare`) stay the paper's exact settings: `compare-losses`, `make eval` and the closed-loop trials
use them, so their figures measure the paper's claim.

The measurements behind each choice are in BENCHMARKS.md ("Accuracy").
"""

from __future__ import annotations

from typing import Any

from rnbf_cli.errors import ConfigError

PRESETS: dict[str, dict[str, Any]] = {
    # The paper's 4 x 256 network on the 297-d positional embedding (config.py's defaults), with
    # iSDF's 200 iterations on the first frame, bfloat16 products in float32 matmuls (AMX /
    # AVX512-BF16 CPUs, tensor cores), and the Huber at the paper's delta 0.05 m divided by delta
    # (`loss.huber_per_delta`): past delta the paper's Huber has slope delta, so the surface pulled
    # 20x weaker than L1 beside the Eikonal term and a field 5-10 cm too low converged slowly. A
    # delta of 0.2 m (the preset's earlier choice) eased that; over delta, office0 at 100 / 300 /
    # 1000 updates went from 4.11 / 3.36 / 2.59 cm (8.6 / 6.4 / 2.6 % of the 0.2-1 m band over by
    # 5 cm) to 3.31 / 2.43 / 2.04 cm (4.8 / 1.0 / 0.8 %, with 200 cloud points): BENCHMARKS.md, "The paper preset's Huber
    # over delta". And every frame's depth points (800 each, averaged per 2 cm voxel) in the `pc` bound, with the
    # near-surface loss out to 1 m of that bound: keyframes are few (two on office0), so surfaces
    # seen between them bounded no later step, and the field rose to the loose bound there
    # (10 % of the 0.2-1 m band over by 5 cm); a tight bound alone only caps the field from above
    # and it sags (-8.5 cm), so it is also the two-sided target within 1 m (office0 4.2 -> 3.4 cm,
    # 10 -> 4.3 % over). BENCHMARKS.md, "Every frame's points in the bound". 800 points, not 200:
    # early on a sparse cloud leaves loose bounds that the band pulls the field up to (office0 at
    # 100 updates, seeds 1 and 3: 5.4 and 6.9 % of the 0.2-1 m band over by 5 cm with 200, 3.5
    # and 3.8 with 800, at 0.3-0.5 cm more L1); BENCHMARKS.md, "Denser frame clouds". And the field it
    # serves is an average of the trained weights (0.8 kept per update, a lag of ~4 updates): the
    # trained field's level jumps by centimetres from one update to the next, so the barrier at the
    # robot jittered 3.4 cm per update (0.6 averaged) and a run's final score was a lottery
    # (office0 at 300 updates: 14.0 -> 6.3 % over 5 cm). BENCHMARKS.md, "The served average".
    # And the frames the clock skips still join the cloud (`sampling.bound_skipped_frames`), with
    # a 7.5 mm margin on its distances: a D435's noise (1.5 cm at 2 m, 3.3 at 3 m) scatters a
    # surface's points into a shell of mostly one-reading voxels, whose nearest point to a sample
    # lies 2.4-3.4 cm short of the surface, and the more frames in the cloud the shorter. The
    # field followed that bound to 2.0 cm below the truth. With the cloud at one density at every
    # rate, one margin fits them all: office0 at 1000 updates 2.52 -> 2.07 cm (0.5 cm: 2.17, 1
    # cm: 1.93), at 100 updates the share over 5 cm 3.7 -> 4.1 / 3.8 % (seeds 0 / 1; without the
    # skipped frames a 5 mm margin put it at 5.8). BENCHMARKS.md, "The cloud's noise shell".
    "paper": {"train.warmup_iters": 200, "train.matmul_precision": "medium", "loss.huber_delta": 0.05,
              "loss.huber_per_delta": True, "sampling.bound_frame_points": 800, "loss.trunc_distance": 1.0,
              "train.served_average": 0.8, "sampling.bound_margin": 0.0075, "sampling.bound_skipped_frames": True},
    # The feature grid (sdf/grid.py) under a 2 x 64 network: 8 levels from 0.5 m to 2 cm cells, 4
    # features each, 2^16 rows per level (8 MB; see the end of this note). The grid has no smooth prior to keep the field
    # growing away from surfaces, so a stronger gradient term (0.5). From the paper preset: every
    # frame's points in the bound with the two-sided band to 1 m, the served average, 100 warm-up
    # updates (the grid needs fewer), the Huber over delta (here first: at the paper's Huber the
    # grid's surface fitted slowly, 2.8 cm on office0 at 300 updates against 2.2). Its own: 400
    # points a frame into the cloud, not 200 (a sparse early cloud leaves loose bounds that the
    # band pulls the field up to: office0 at 100 updates, 4.7-6.4 % of the 0.2-1 m band over by 5
    # cm over four seeds, 3.9-4.6 % with 400; BENCHMARKS.md, "Denser frame clouds") with a 1.25
    # cm margin on the cloud's distances (the nearest of many averaged points lies a little close,
    # and the nearer the denser the cloud: at 1 cm with 400 points office0 at 1000 updates scored
    # 2.01 cm, at 1.25 cm 1.98), and learning rates 0.002 (MLP) and 0.005 (table). For real time
    # on a 2-core CPU: 150 rays a frame (the window's 750; office0 scored the same as with 200,
    # 2.76 / 2.26 / 1.95 cm at 100 / 300 / 1000 updates with the 200-point cloud, 120 put 5.4 % of
    # the band over at 100)
    # and 32 samples per keyframe-test ray (iSDF's 400 rays at half the cost; the same keyframes on
    # 7-Scenes). BENCHMARKS.md, "The fast preset". The skipped frames join its cloud too (office0
    # at 100 updates: 4.5 -> 3.2 % over 5 cm, 2.82 -> 2.85 cm; no frame is skipped at 300 or 1000).
    # In place of the 1.25 cm margin, each voxel's own, from a D435's noise (the paper's camera):
    # 0.0037 r^2 / sqrt(readings) (`sampling.bound_range_margin`). Office0 at 100 / 300 / 1000
    # updates: 2.84 / 2.26 / 1.97 -> 2.68 / 2.07 / 1.76 cm, 3.2 / 3.6 / 2.7 -> 3.3 / 3.6 / 2.7 %
    # over; 7-Scenes' Kinect 1.69 -> 1.71 cm. The paper preset keeps its constant margin: with
    # this one, 3.31 cm but 4.9 % over at 100 updates (BENCHMARKS.md, "A margin per voxel").
    # Four features a cell in half the rows, the same 8 MB: 2 features at 2^17 rows scored 2.68 /
    # 2.07 / 1.76 cm (3.3 / 3.6 / 2.7 % over), 4 at 2^16 2.53 / 1.91 / 1.66 (2.7 / 3.0 / 2.3 %);
    # seeds 1-3 at 100 updates 2.50-2.72 cm, 3.1-3.5 %. It costs 10 % more time on 7-Scenes
    # (real-time factor 1.28 -> 1.41); 4 features at 2^17 rows were 20-35 % slower for no gain at
    # 300 and 1000 updates, 10 levels 8 % slower for less (BENCHMARKS.md, "Four features a cell").
    "fast": {"model.encoding": "grid", "model.hidden_layers": 2, "model.hidden_dim": 64, "model.concat_layer": 0,
             "model.scale_output": 1.0, "model.grid_features": 4, "model.grid_log2_table": 16,
             "optim.lr": 0.002, "optim.grid_lr": 0.005,
             "loss.grad_weight": 0.5, "loss.huber_delta": 0.05, "loss.huber_per_delta": True,
             "loss.trunc_distance": 1.0, "sampling.bound_frame_points": 400, "sampling.bound_margin": 0.0,
             "sampling.bound_range_margin": 0.0037,
             "sampling.rays_per_frame": 150, "train.served_average": 0.8, "train.warmup_iters": 100,
             "train.matmul_precision": "medium", "keyframes.render_samples": 32,
             "sampling.bound_skipped_frames": True},
    # The paper's exact settings, config.py's defaults alone: what compare-losses (`make eval`)
    # and the closed-loop trials train with, so that they measure the paper's own method.
    "bare": {},
}
DEFAULT_PRESET = "paper"  # what `rnbf train` uses without --preset


def resolve_preset(name: str | None) -> str:
    """The preset's name, the default one for None."""
    return DEFAULT_PRESET if name is None else name


def preset_values(name: str | None) -> dict[str, Any]:
    """The keys a preset sets (the default preset for None); one line naming the choices if unknown."""
    name = DEFAULT_PRESET if name is None else name
    if name not in PRESETS:
        raise ConfigError(f"--preset {name}: unknown preset; known: " + ", ".join(PRESETS))
    return dict(PRESETS[name])
