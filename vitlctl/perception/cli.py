"""Command functions of the pose estimator (``train``, ``export onnx``, ``eval perception``), registered by
``vitlctl/cli/__init__.py``.

Bad input stops with one line and exit code 2.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console

from vitlctl.console import ProgressLog
from vitlctl.console import fail as _fail

console = Console()



def train_cmd(
    out: Path = typer.Option(None, "--out", "-o", help="Run folder (default runs/train/<date>-<time>/)."),
    resume: Path = typer.Option(None, "--resume", help="Resume a run: its folder or a checkpoint file."),
    steps: int = typer.Option(6000, help="Optimiser steps (the schedule's length)."),
    max_minutes: float = typer.Option(0.0, help="Wall-clock budget; the schedule follows time if it runs out first."),
    batch_size: int = typer.Option(16, help="Frames per step."),
    lr: float = typer.Option(7e-4, help="Peak learning rate (AdamW)."),
    warmup_steps: int = typer.Option(300, help="Linear learning-rate warm-up steps (the EMA starts after them); keep "
                                     "it well under the steps a --max-minutes budget allows."),
    n_train: int = typer.Option(24000, help="Rendered training frames (cached under runs/cache/perception)."),
    seed: int = typer.Option(0, help="Seed of initialisation and batch order."),
    data_seed: int = typer.Option(1, help="Seed of the rendered training frames (validation uses data_seed + 1)."),
    checkpoint_every: int = typer.Option(250, help="Write checkpoints/last.pt every this many steps."),
    keep_every: int = typer.Option(0, help="Also keep checkpoints/step_N.pt every this many steps (0: never)."),
    val_every: int = typer.Option(250, help="Validate (and update val.csv/json/png) every this many steps."),
    threads: int = typer.Option(2, help="torch threads."),
    bf16: bool = typer.Option(None, help="bfloat16 autocast for the backbone (the heads stay float32); default: where "
                              "the CPU computes bfloat16 natively (AVX-512 BF16 or AMX; on an AVX2 CPU it is emulated, "
                              "8x slower than float32) or on a GPU."),
    depth: int = typer.Option(18, help="ResNet depth: 18, 34 or 50."),
    width: float = typer.Option(0.5, help="ResNet channel multiplier."),
    d_model: int = typer.Option(128, help="Transformer width."),
    layers: int = typer.Option(2, help="Encoder and decoder layers (each)."),
    gaussian_fraction: float = typer.Option(0.0, help="Share of every batch rendered by the Gaussian-splatting "
                                            "renderer (renderer=gaussian, a cache of its own); 0: mesh frames only."),
    n_train_gaussian: int = typer.Option(3000, help="Rendered Gaussian-renderer training frames (with "
                                         "--gaussian-fraction > 0; validation: 200 frames)."),
    gaussian_seed: int = typer.Option(101, help="Seed of the Gaussian-renderer training frames (validation uses "
                                      "gaussian_seed + 1)."),
    init: Path = typer.Option(None, help="Fine-tune: start from this checkpoint's weights and architecture (training "
                              "or inference checkpoint, e.g. checkpoints/tnnmo_cpu.pt) with a fresh optimiser and "
                              "schedule; --depth/--width/--d-model/--layers are then the checkpoint's."),
    ship_to: Path = typer.Option(None, help="Also write the EMA weights as an inference checkpoint here."),
    envelope: str = typer.Option("corridor", help="Where the frames are drawn: corridor (the outback corridor, "
                                 "data.TRAIN_ENVELOPE) or volume (the flight volume, volume.FLIGHT_VOLUME: 2-25 m, "
                                 "3-45 deg up, +-60 deg about the stern axis, -1.5..+1 EV) or flight (both: "
                                 "data.FLIGHT_ENVELOPE, 35 % corridor, 65 % volume)."),
):
    """Train TNN-MO on the project's own renders (seeded, resumable, validation curve in the run folder)."""
    from vitlctl.perception.model import TnnmoModelConfig
    from vitlctl.perception.train import TrainConfig, default_run_dir, export_weights, native_bf16, train

    for name, v in (("steps", steps), ("batch-size", batch_size), ("n-train", n_train), ("threads", threads),
                    ("checkpoint-every", checkpoint_every), ("val-every", val_every)):
        if v <= 0:
            _fail(f"--{name}: must be > 0, got {v}")
    if depth not in (18, 34, 50):
        _fail(f"--depth: must be 18, 34 or 50, got {depth}")
    if lr <= 0 or width <= 0 or max_minutes < 0:
        _fail("--lr and --width must be > 0, --max-minutes >= 0")
    if not 0.0 <= gaussian_fraction <= 1.0:
        _fail(f"--gaussian-fraction: must be in [0, 1], got {gaussian_fraction}")
    if warmup_steps < 0:
        _fail(f"--warmup-steps: must be >= 0, got {warmup_steps}")
    if n_train_gaussian <= 0:
        _fail(f"--n-train-gaussian: must be > 0, got {n_train_gaussian}")
    from vitlctl.perception.train import ENVELOPES

    if envelope not in ENVELOPES:
        _fail(f"--envelope: one of {', '.join(ENVELOPES)}, got {envelope!r}")
    if init is not None and resume is not None:
        _fail("--init and --resume: give one of them (a resumed run keeps its own weights)")
    if init is not None and not Path(init).is_file():
        _fail(f"--init: {init}: no such checkpoint")
    run_dir = Path(out) if out else (Path(resume) if resume and Path(resume).is_dir() else default_run_dir())
    cfg = None
    if resume is None:
        model = TnnmoModelConfig(backbone_depth=depth, width=width, d_model=d_model, encoder_layers=layers,
                                 decoder_layers=layers, n_heads=max(1, d_model // 32), ffn_dim=4 * d_model)
        cfg = TrainConfig(steps=steps, batch_size=batch_size, lr=lr, warmup_steps=warmup_steps, n_train=n_train, seed=seed, train_seed=data_seed,
                          val_seed=data_seed + 1, checkpoint_every=checkpoint_every, keep_every=keep_every,
                          val_every=val_every, threads=threads,
                          bf16=native_bf16() if bf16 is None else bf16, max_minutes=max_minutes, model=model,
                          gaussian_fraction=gaussian_fraction, n_train_gaussian=n_train_gaussian,
                          gaussian_seed=gaussian_seed, init=str(init) if init else "", envelope=envelope)
    from vitlctl.config import ConfigError

    try:
        row = train(cfg, run_dir, resume=resume, log=lambda m: console.print(m, highlight=False))
    except (FileNotFoundError, ConfigError) as exc:
        _fail(str(exc))
    console.print(f"run folder: {run_dir}  (val.csv, val.json, val.png, checkpoints/last.pt)", highlight=False)
    console.print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}), highlight=False)
    if ship_to:
        try:
            export_weights(run_dir / "checkpoints" / "last.pt", Path(ship_to))
        except ConfigError as exc:
            _fail(str(exc))
        console.print(f"wrote {ship_to}", highlight=False)


def export_onnx_cmd(
    out: Path = typer.Argument(Path("runs/export/tnnmo.onnx"), help="The .onnx file to write."),
    checkpoint: Path = typer.Option(None, help="TNN-MO checkpoint (default: the shipped checkpoints/tnnmo_cpu.pt)."),
    frames: int = typer.Option(2, help="Rendered frames to check the export on."),
    json_path: Path = typer.Option(None, "--json", help="Also write the check's figures here."),
):
    """Export TNN-MO to ONNX and check it against the torch output (onnxruntime)."""
    from vitlctl.perception.estimator import DEFAULT_CHECKPOINT
    from vitlctl.perception.onnx_export import export_and_check
    from vitlctl.perception.train import load_model

    ck = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
    if not ck.exists():
        _fail(f"{ck}: no such checkpoint")
    if frames <= 0:
        _fail(f"--frames: must be > 0, got {frames}")
    from vitlctl.config import ConfigError

    try:
        model, _ = load_model(ck)
    except ConfigError as exc:
        _fail(str(exc))
    try:
        with console.status("exporting and checking ..."):
            res = export_and_check(model, out, frames)
    except ImportError as exc:
        _fail(f"{exc.name}: not installed (pip install onnx onnxruntime)")
    except OSError as exc:
        _fail(f"{out}: cannot write ({exc.strerror})")
    d = res["max_abs_diff"]
    console.print(f"wrote {res['path']} ({res['bytes'] / 1e6:.1f} MB); onnxruntime vs torch on {res['frames_checked']} "
                  f"frames: keypoints {d['kp_px']:.2e} px, presence logits {d['presence_logit']:.2e}, "
                  f"log sigma {d['log_sigma']:.2e} (max abs)", highlight=False)
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(res, indent=2))


def eval_perception_cmd(
    json_path: Path = typer.Option(Path("runs/eval/perception.json"), "--json", help="Where to write the figures."),
    n: int = typer.Option(200, "-n", help="Held-out frames."),
    seed: int = typer.Option(None, help="Seed of the held-out frames (default: data.EVAL_SEED)."),
    checkpoint: Path = typer.Option(None, help="TNN-MO checkpoint (default: the shipped checkpoints/tnnmo_cpu.pt)."),
    threads: int = typer.Option(2, help="torch threads."),
    cov_scale: float = typer.Option(None, help="Scale of the fixes' covariance (default: perception=tnnmo's)."),
    calibration: bool = typer.Option(False, "--calibration", help="Use the calibration frames (data.CALIBRATION_SEED) "
                                     "instead of the held-out ones: the per-frame covariance scale is measured there."),
    volume: bool = typer.Option(False, "--volume", help="Over the flight volume (volume.FLIGHT_VOLUME), by bin of "
                                "range, elevation, azimuth, lighting, share in frame and renderer, instead of the "
                                "outback mission's envelope."),
    renderers: str = typer.Option("mesh,gaussian", help="--volume: the renderers whose frames are evaluated "
                                  "(comma-separated; n frames each)."),
    outside: int = typer.Option(0, help="--volume: also this many frames per renderer from outside the volume (the "
                                "estimator must refuse them)."),
    checkpoint_splats: Path = typer.Option(None, help="--volume: the checkpoint for Gaussian-splat frames (default: "
                                           "perception=tnnmo's checkpoint_splats, or --checkpoint when that is given)."),
):
    """Pose error (m, % of range, deg), correct-fix rate, gross errors and NEES on renders the model never saw."""
    from vitlctl.config.perception import TnnmoPerceptionConfig
    from vitlctl.perception.data import CALIBRATION_SEED, EVAL_SEED
    from vitlctl.perception.estimator import TnnmoEstimator
    from vitlctl.perception.eval import evaluate, print_table

    if n <= 0:
        _fail(f"-n: must be > 0, got {n}")
    if calibration and seed is not None:
        _fail("--calibration and --seed: give one of them")
    if seed is None:
        seed = CALIBRATION_SEED if calibration else EVAL_SEED
    scale = TnnmoPerceptionConfig().cov_scale if cov_scale is None else cov_scale
    if not scale > 0:
        _fail(f"--cov-scale: must be > 0, got {scale}")
    if volume:
        _eval_volume(n, seed, checkpoint, checkpoint_splats, renderers, outside, threads, scale, json_path)
        return
    from vitlctl.config import ConfigError

    try:
        est = TnnmoEstimator(checkpoint, threads=threads, cov_scale=scale)
    except (FileNotFoundError, ConfigError) as exc:
        _fail(str(exc))
    with ProgressLog("eval perception", n, console, transient=True) as bar:  # frames done; a log: every 10 s
        res = evaluate(est, n=n, seed=seed, progress=lambda i, _n: bar.update(i, "frames evaluated"))
    print_table(res, console)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(res, indent=2))
    console.print(f"wrote {json_path}", highlight=False)


def _eval_volume(n: int, seed: int, checkpoint, checkpoint_splats, renderers: str, outside: int, threads: int,
                 scale: float, json_path: Path) -> None:
    """``eval perception --volume``: every renderer's frames through the checkpoint a flight would use for it."""
    from vitlctl.config import ConfigError
    from vitlctl.config.perception import TnnmoPerceptionConfig
    from vitlctl.perception.data import RENDERERS, make_renderer
    from vitlctl.perception.estimator import TnnmoEstimator
    from vitlctl.perception.eval import evaluate_volume, print_volume_table

    names = [r.strip() for r in renderers.split(",") if r.strip()]
    bad = [r for r in names if r not in RENDERERS]
    if bad or not names:
        _fail(f"--renderers: {', '.join(bad) or 'none given'}: one or more of {', '.join(RENDERERS)}")
    if outside < 0:
        _fail(f"--outside: must be >= 0, got {outside}")
    pc = TnnmoPerceptionConfig()
    mesh_ck = checkpoint or Path(pc.checkpoint)
    splat_ck = checkpoint_splats or checkpoint or Path(pc.checkpoint_splats or pc.checkpoint)
    estimators = {}
    try:
        for name in names:
            est = TnnmoEstimator(splat_ck if name == "gaussian" else mesh_ck, threads=threads, cov_scale=scale)
            estimators[name] = (est, make_renderer(name))
    except (FileNotFoundError, ConfigError) as exc:
        _fail(str(exc))
    with ProgressLog("eval perception", len(names) * (n + outside), console, transient=True) as bar:
        res = evaluate_volume(estimators, n=n, seed=seed, n_outside=outside,
                              progress=lambda i, _n: bar.update(i, "frames evaluated"))
    print_volume_table(res, console)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(res, indent=2))
    console.print(f"wrote {json_path}", highlight=False)
