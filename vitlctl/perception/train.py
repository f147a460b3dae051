"""Training TNN-MO on the project's own renders (``vitlctl train``).

Data: frames rendered by the mesh renderer with domain randomisation from body
poses over ``data.TRAIN_ENVELOPE`` (the outback leg and beyond), pre-rendered
once into a memory-mapped cache under ``runs/cache/perception/`` (the mesh
renderer is fast, but the two cores are better spent on the network), plus a
separate validation set (another seed).  ``gaussian_fraction`` > 0 mixes in
frames of the 3D Gaussian Splatting renderer (``renderer=gaussian``: a second
cache with its own data seed, validated on its own set too): that share of
every batch comes from it.  ``init`` starts from another checkpoint's weights
(and its architecture) with a fresh optimiser and schedule: fine-tuning.
Training is seeded and resumable: a
checkpoint holds the weights, their exponential moving average (EMA, what is
validated and shipped), the optimiser, the step and the RNG states.

Loss per frame (keypoints in full-resolution pixels):

* L1 of the coarse and of every refinement stage's keypoints, over keypoints
  in front of the camera and within 20 % outside the image, weighted 1 when
  visible and ``occluded_weight`` when hidden (the network still places hidden
  box corners, which PnP may use when it is confident about them);
* a Laplace negative log-likelihood that trains ``log_sigma`` on the final
  residual (detached, so the sigma head does not pull on the keypoints);
* binary cross-entropy of visibility (every keypoint) and of presence (a
  component is present with at least ``MIN_VISIBLE_FOR_PRESENCE`` visible
  keypoints; query 6 is present when no component is).
"""

from __future__ import annotations

import csv
import json
import pickle
import re
import zipfile
import math
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from vitlctl.config import ConfigError

from vitlctl.perception.data import (FLIGHT_ENVELOPE, MIN_VISIBLE_FOR_PRESENCE, TRAIN_ENVELOPE, CacheSpec, FrameCache,
                                    build_cache, envelope_to_dict)
from vitlctl.perception.volume import FLIGHT_VOLUME
from vitlctl.perception.model import FRAME_HEIGHT, FRAME_WIDTH, Tnnmo, TnnmoModelConfig, count_parameters

CHECKPOINT_VERSION = 1
ENVELOPES = ("corridor", "volume", "flight")  # TrainConfig.envelope: data.TRAIN_ENVELOPE, volume.FLIGHT_VOLUME,
# data.FLIGHT_ENVELOPE


@dataclass
class TrainConfig:
    """Everything a training run depends on (saved in every checkpoint and in the run folder)."""

    steps: int = 6000
    batch_size: int = 16
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 300
    min_lr_ratio: float = 0.03
    ema_decay: float = 0.998
    n_train: int = 24000
    n_val: int = 512
    train_seed: int = 1
    val_seed: int = 2
    seed: int = 0
    checkpoint_every: int = 500
    val_every: int = 250
    val_frames: int = 256
    threads: int = 2
    bf16: bool = True
    occluded_weight: float = 0.3
    max_minutes: float = 0.0  # wall-clock budget: the schedule follows whichever of steps and time runs out first
    keep_every: int = 0  # also keep checkpoints/step_NNNNNN.pt every this many steps (0: only last.pt)
    gaussian_fraction: float = 0.0  # share of every batch rendered by the Gaussian renderer (0: mesh frames only)
    n_train_gaussian: int = 3000
    n_val_gaussian: int = 200
    gaussian_seed: int = 101  # seed of the Gaussian training frames; their validation set uses gaussian_seed + 1
    init: str = ""  # checkpoint (training or inference) whose weights and architecture the run starts from
    envelope: str = "corridor"  # where the frames are drawn: corridor (data.TRAIN_ENVELOPE), volume (FLIGHT_VOLUME)
    # or flight (data.FLIGHT_ENVELOPE: both)
    model: TnnmoModelConfig = field(default_factory=TnnmoModelConfig)

    def data_envelope(self):
        """The poses (and, for the volume, the lighting) this run's frames are drawn from."""
        if self.envelope not in ENVELOPES:
            raise ValueError(f"envelope: one of {', '.join(ENVELOPES)}, got {self.envelope!r}")
        return {"corridor": TRAIN_ENVELOPE, "volume": FLIGHT_VOLUME, "flight": FLIGHT_ENVELOPE}[self.envelope]

    @staticmethod
    def from_dict(d: dict) -> "TrainConfig":
        d = dict(d)
        model = TnnmoModelConfig.from_dict(d.pop("model", {}))
        known = set(TrainConfig.__dataclass_fields__)
        return TrainConfig(**{k: v for k, v in d.items() if k in known}, model=model)


# --------------------------------------------------------------------------- targets and loss


@dataclass
class Batch:
    images: torch.Tensor  # (B, 3, h, w) float [0, 255] at the network input resolution
    uv_n: torch.Tensor  # (B, 6, 32, 2) normalised targets (0 where invalid)
    coord_w: torch.Tensor  # (B, 6, 32) weight of the coordinate loss
    visible: torch.Tensor  # (B, 6, 32) float
    presence: torch.Tensor  # (B, 7) float


def make_batch(cache: FrameCache, idx: np.ndarray, occluded_weight: float = 0.3) -> Batch:
    """Network inputs and targets of cache frames ``idx``."""
    idx = np.sort(np.asarray(idx))
    img = torch.from_numpy(np.ascontiguousarray(cache.images[idx])).permute(0, 3, 1, 2).float()
    uv = cache.uv[idx].astype(np.float64)
    vis = cache.visible[idx]
    depth = cache.depth[idx]
    uv_n = np.stack([(uv[..., 0] + 0.5) / FRAME_WIDTH, (uv[..., 1] + 0.5) / FRAME_HEIGHT], axis=-1)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(uv_n).all(-1) & (depth > 0.3) & (np.abs(uv_n - 0.5) < 0.7).all(-1)
    w = np.where(vis, 1.0, occluded_weight) * ok
    uv_n = np.where(ok[..., None], uv_n, 0.0)
    present = vis.sum(-1) >= MIN_VISIBLE_FOR_PRESENCE
    presence = np.concatenate([present, ~present.any(-1, keepdims=True)], axis=-1)
    f = lambda a: torch.from_numpy(np.ascontiguousarray(a)).float()  # noqa: E731
    return Batch(img, f(uv_n), f(w), f(vis), f(presence))


def concat_batches(batches: list[Batch]) -> Batch:
    """One batch of the frames of several (same input resolution)."""
    if len(batches) == 1:
        return batches[0]
    return Batch(*(torch.cat([getattr(b, f) for b in batches]) for f in Batch.__dataclass_fields__))


def gaussian_count(batch_size: int, fraction: float, rng: np.random.Generator) -> int:
    """How many of a batch's frames come from the Gaussian cache: ``fraction * batch_size``, its fractional part
    rounded up with that probability (so the mean share is exact).  Draws nothing when the product is whole."""
    x = fraction * batch_size
    k = math.floor(x)
    if x > k and rng.random() < x - k:
        k += 1
    return min(k, batch_size)


def sample_batch(rng: np.random.Generator, batch_size: int, mesh: FrameCache, gaussian: FrameCache | None = None,
                 gaussian_fraction: float = 0.0, occluded_weight: float = 0.3) -> Batch:
    """A training batch: ``gaussian_count`` frames drawn from ``gaussian`` and the rest from ``mesh`` (each without
    replacement); with no Gaussian cache or fraction, exactly the draws of the mesh-only loop."""
    k = gaussian_count(batch_size, gaussian_fraction, rng) if gaussian is not None else 0
    parts = []
    if batch_size - k > 0:
        parts.append(make_batch(mesh, rng.choice(len(mesh), batch_size - k, replace=False), occluded_weight))
    if k > 0:
        parts.append(make_batch(gaussian, rng.choice(len(gaussian), k, replace=False), occluded_weight))
    return concat_batches(parts)


def loss_terms(out: dict, batch: Batch) -> dict[str, torch.Tensor]:
    """Every loss term (scalars); ``total`` is their weighted sum."""
    scale = torch.tensor([FRAME_WIDTH, FRAME_HEIGHT], dtype=torch.float32)
    w = batch.coord_w
    norm = w.sum().clamp_min(1.0)

    def l1_px(kp):
        return (((kp.float() - batch.uv_n) * scale).abs().sum(-1) * w).sum() / norm

    terms = {"coarse": l1_px(out["kp_coarse"])}
    for s, kp in enumerate(out["kp_stages"]):
        terms[f"refine{s}"] = l1_px(kp)
    err = ((out["kp"].detach().float() - batch.uv_n) * scale).abs()  # (B, 6, 32, 2) px
    b = out["log_sigma"].float()
    nll = (err.sum(-1) / (2 * b.exp()) + b)  # Laplace per axis, both axes share b: |e|/b + log b, halved
    terms["sigma"] = (nll * (w > 0)).sum() / (w > 0).sum().clamp_min(1)
    terms["visibility"] = F.binary_cross_entropy_with_logits(out["vis_logit"].float(), batch.visible)
    terms["presence"] = F.binary_cross_entropy_with_logits(out["presence_logit"].float(), batch.presence)
    total = 0.2 * terms["coarse"] + sum(terms[f"refine{s}"] * (0.5 if s + 1 < len(out["kp_stages"]) else 1.0)
                                         for s in range(len(out["kp_stages"])))
    total = total + 0.1 * terms["sigma"] + 2.0 * terms["visibility"] + 2.0 * terms["presence"]
    terms["total"] = total
    return terms


# --------------------------------------------------------------------------- checkpoints


def save_checkpoint(path: Path, *, model: Tnnmo, ema: Tnnmo, opt, step: int, cfg: TrainConfig, rng: np.random.Generator,
                    history: list[dict], elapsed_s: float = 0.0) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save({
        "version": CHECKPOINT_VERSION, "step": step, "model_config": cfg.model.to_dict(), "train_config": asdict(cfg),
        "model": model.state_dict(), "ema": ema.state_dict(), "optimizer": opt.state_dict(),
        "numpy_rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "history": history,
        "elapsed_s": elapsed_s, "envelope": envelope_to_dict(cfg.data_envelope()),
    }, tmp)
    tmp.replace(path)


class CheckpointError(ConfigError):
    """A checkpoint that cannot be used: missing, a folder, truncated, corrupt, not ours, or holding code."""


def read_checkpoint(path: str | Path, map_location: str = "cpu", need: tuple[str, ...] = ("model_config",)) -> dict:
    """A training or inference checkpoint as tensors and plain values, loaded with ``weights_only=True`` (a
    checkpoint that would run code on loading is refused); every problem is one ``CheckpointError`` line naming
    the file."""
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"{path}: is a folder, not a checkpoint file")
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    if not zipfile.is_zipfile(path):
        raise CheckpointError(f"{path}: not a readable checkpoint (truncated or corrupt: not a PyTorch archive)")
    try:
        ck = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        m = re.search(r"(?:unsupported|Unsupported global:) GLOBAL ([\w.]+)", str(exc))
        what = f"it would import {m.group(1)}" if m else "it holds objects other than tensors and plain values"
        raise CheckpointError(f"{path}: refused: not plain tensors and values ({what}; loaded with weights_only)") \
            from None
    except (RuntimeError, EOFError, OSError, ValueError, KeyError) as exc:
        what = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path}: not a readable checkpoint (truncated or corrupt: {what})") from None
    if not isinstance(ck, dict) or any(k not in ck for k in need):
        raise CheckpointError(f"{path}: not a TNN-MO checkpoint (it has no {', '.join(need)})")
    if "state_dict" not in ck and "ema" not in ck:
        raise CheckpointError(f"{path}: not a TNN-MO checkpoint (it has no weights: state_dict or ema)")
    return ck


def export_weights(checkpoint: Path, out: Path, note: dict | None = None) -> Path:
    """A small inference checkpoint (EMA weights in float16, model config, note) from a training checkpoint."""
    ck = read_checkpoint(checkpoint, need=("model_config", "ema", "step", "train_config"))
    state = {k: (v.half() if v.is_floating_point() else v) for k, v in ck["ema"].items()}
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"version": CHECKPOINT_VERSION, "kind": "tnnmo-weights", "model_config": ck["model_config"],
                "state_dict": state, "step": ck["step"], "train_config": ck["train_config"], "note": note or {},
                "envelope": ck.get("envelope", envelope_to_dict(TRAIN_ENVELOPE))}, out)
    return out


def load_model(path: str | Path, map_location: str = "cpu") -> tuple[Tnnmo, dict]:
    """The network stored in a training or an inference checkpoint (EMA weights, float32, eval mode)."""
    ck = read_checkpoint(path, map_location)
    try:
        model = Tnnmo(TnnmoModelConfig.from_dict(ck["model_config"]))
        state = ck.get("state_dict") or ck["ema"]
        model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state.items()})
    except (RuntimeError, TypeError, ValueError, KeyError, AttributeError) as exc:
        what = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path}: its weights do not fit its network ({what})") from None
    model.eval()
    return model, ck


# --------------------------------------------------------------------------- validation


@torch.no_grad()
def native_bf16() -> bool:
    """Whether this machine computes bfloat16 natively (oneDNN's check: AVX-512 BF16 or AMX), or has a GPU.

    Where it does not, autocast emulates bfloat16: a training step on an AVX2 CPU measured 15.2 s against
    1.9 s in float32 (16 frames, 2 threads), so training defaults to float32 there."""
    if torch.cuda.is_available():
        return True
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def validate(model: Tnnmo, cache: FrameCache, n: int, bf16: bool = False, batch_size: int = 32) -> dict:
    """Keypoint error [px, full resolution] on visible keypoints and presence accuracy over the first ``n`` frames."""
    model.eval()
    errs, conf_errs, pres_ok, pres_n = [], [], 0, 0
    for a in range(0, min(n, len(cache)), batch_size):
        idx = np.arange(a, min(a + batch_size, n, len(cache)))
        batch = make_batch(cache, idx)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = model(batch.images, reduced=True)
        scale = torch.tensor([FRAME_WIDTH, FRAME_HEIGHT])
        e = ((out["kp"].float() - batch.uv_n) * scale).norm(dim=-1)
        vis = batch.visible > 0
        errs.append(e[vis].numpy())
        confident = vis & (out["log_sigma"] < math.log(2.0))
        conf_errs.append(e[confident].numpy())
        pres = (out["presence_logit"] > 0).float()
        pres_ok += int((pres == batch.presence).sum())
        pres_n += pres.numel()
    e = np.concatenate(errs)
    ce = np.concatenate(conf_errs)
    return {
        "kp_err_px_median": float(np.median(e)), "kp_err_px_mean": float(np.mean(e)),
        "kp_err_px_p90": float(np.percentile(e, 90)),
        "kp_err_px_median_confident": float(np.median(ce)) if ce.size else float("nan"),
        "presence_accuracy": pres_ok / max(pres_n, 1),
    }


def plot_history(history: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [h for h in history if "kp_err_px_median" in h]
    if not rows:
        return
    steps = [h["step"] for h in rows]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].plot(steps, [h["kp_err_px_median"] for h in rows], label="median (visible)")
    ax[0].plot(steps, [h["kp_err_px_p90"] for h in rows], label="90th percentile")
    if any("gaussian_kp_err_px_median" in h for h in rows):
        g = [h for h in rows if "gaussian_kp_err_px_median" in h]
        ax[0].plot([h["step"] for h in g], [h["gaussian_kp_err_px_median"] for h in g], label="median, Gaussian frames")
        ax[0].plot([h["step"] for h in g], [h["gaussian_kp_err_px_p90"] for h in g], label="90th pct, Gaussian frames")
    ax[0].set_yscale("log")
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("keypoint error [px at 640x480]")
    ax[0].grid(True, which="both", alpha=0.3)
    ax[0].legend()
    ax[1].plot(steps, [h["train_loss"] for h in rows], label="train loss (EMA of batches)")
    ax[1].plot(steps, [h["presence_accuracy"] for h in rows], label="presence accuracy (val)")
    ax[1].set_xlabel("step")
    ax[1].grid(True, alpha=0.3)
    ax[1].legend()
    fig.suptitle("TNN-MO validation curve")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_history(history: list[dict], run_dir: Path) -> None:
    rows = [h for h in history if "kp_err_px_median" in h]
    (run_dir / "val.json").write_text(json.dumps(rows, indent=1))
    if rows:
        with open(run_dir / "val.csv", "w", newline="") as fh:
            wr = csv.DictWriter(fh, fieldnames=list(rows[-1].keys()))
            wr.writeheader()
            for r in rows:
                wr.writerow({k: r.get(k, "") for k in rows[-1].keys()})
    plot_history(history, run_dir / "val.png")


# --------------------------------------------------------------------------- the loop


def progress_of(step: int, elapsed_s: float, cfg: TrainConfig) -> float:
    """Fraction of the run done: by steps, or by wall time when ``max_minutes`` is set and comes first."""
    frac = step / max(cfg.steps, 1)
    if cfg.max_minutes > 0:
        frac = max(frac, elapsed_s / (60.0 * cfg.max_minutes))
    return frac


def lr_at(step: int, cfg: TrainConfig, progress: float | None = None) -> float:
    """Linear warm-up over ``warmup_steps``, then a cosine over the run's progress down to ``min_lr_ratio``."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    t = step / max(cfg.steps, 1) if progress is None else progress
    return cfg.lr * (cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * min(t, 1.0))))


def default_run_dir(root: Path = Path("runs/train")) -> Path:
    return root / datetime.now().strftime("%Y-%m-%d-%H-%M-%S")


def resolve_resume(path: Path) -> Path:
    """A checkpoint file, or a run folder (its ``checkpoints/last.pt``)."""
    path = Path(path)
    if path.is_dir():
        path = path / "checkpoints" / "last.pt"
    if not path.exists():
        raise FileNotFoundError(f"{path}: no checkpoint to resume from")
    return path


def train(cfg: TrainConfig | None, run_dir: Path, resume: Path | None = None, caches: tuple | None = None,
          progress: bool = True, log=print, stop_after: int = 0) -> dict:
    """Train (or resume) into ``run_dir``; returns the last validation row.

    ``caches`` = (train, val) ``FrameCache`` objects, or (train, val,
    gaussian_train, gaussian_val) with ``gaussian_fraction`` > 0, to use instead
    of building them from ``cfg`` (tests); ``stop_after`` > 0 stops (with a checkpoint) at
    that step as an interruption would; with ``resume`` and no ``cfg`` the
    checkpoint's config is used.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    ck = None
    if resume is not None:
        ck = read_checkpoint(resolve_resume(resume), need=("model_config", "model", "ema", "optimizer", "step",
                                                           "train_config", "numpy_rng", "torch_rng", "history"))
        cfg = TrainConfig.from_dict(ck["train_config"]) if cfg is None else cfg
        cfg.model = TnnmoModelConfig.from_dict(ck["model_config"])
    elif cfg is None:
        cfg = TrainConfig()
    init = None
    if ck is None and cfg.init:
        init = read_checkpoint(Path(cfg.init))
        cfg.model = TnnmoModelConfig.from_dict(init["model_config"])
    if not 0.0 <= cfg.gaussian_fraction <= 1.0:
        raise ValueError(f"gaussian_fraction: must be in [0, 1], got {cfg.gaussian_fraction}")
    torch.set_num_threads(max(1, cfg.threads))
    (run_dir / "train_config.json").write_text(json.dumps(asdict(cfg), indent=2))
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    if caches is None:
        log("preparing the rendered data (cached under runs/cache/perception) ...")
        env = cfg.data_envelope()
        train_cache = build_cache(CacheSpec(cfg.n_train, cfg.train_seed, cfg.model.input_downsample, env))
        val_cache = build_cache(CacheSpec(cfg.n_val, cfg.val_seed, cfg.model.input_downsample, env))
        gtrain_cache = gval_cache = None
        if cfg.gaussian_fraction > 0:
            log("preparing the Gaussian-renderer frames ...")
            f = cfg.model.input_downsample
            gtrain_cache = build_cache(CacheSpec(cfg.n_train_gaussian, cfg.gaussian_seed, f, env, renderer="gaussian"))
            gval_cache = build_cache(CacheSpec(cfg.n_val_gaussian, cfg.gaussian_seed + 1, f, env, renderer="gaussian"))
    else:
        train_cache, val_cache, gtrain_cache, gval_cache = (tuple(caches) + (None, None))[:4]
    if cfg.gaussian_fraction > 0 and gtrain_cache is None:
        raise ValueError("gaussian_fraction > 0 needs a Gaussian training cache")
    model = Tnnmo(cfg.model)
    ema = Tnnmo(cfg.model)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step = 0
    elapsed0 = 0.0
    history: list[dict] = []
    if ck is not None:
        model.load_state_dict(ck["model"])
        ema.load_state_dict(ck["ema"])
        opt.load_state_dict(ck["optimizer"])
        step = int(ck["step"])
        rng.bit_generator.state = ck["numpy_rng"]
        torch.set_rng_state(ck["torch_rng"])
        history = list(ck["history"])
        elapsed0 = float(ck.get("elapsed_s", 0.0))
        log(f"resumed at step {step}")
    else:
        if init is not None:
            state = init.get("state_dict") or init["ema"]
            model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state.items()})
            log(f"initialised from {cfg.init} (step {init.get('step', '?')})")
        ema.load_state_dict(model.state_dict())
    for p in ema.parameters():
        p.requires_grad_(False)
    log(f"TNN-MO: {count_parameters(model):,} parameters, input {model.input_size[1]}x{model.input_size[0]}, "
        f"{len(train_cache)} training frames, {'bfloat16' if cfg.bf16 else 'float32'} backbone"
        + (f" + {len(gtrain_cache)} Gaussian-renderer frames ({cfg.gaussian_fraction:.0%} of each batch)"
           if gtrain_cache is not None and cfg.gaussian_fraction > 0 else ""))

    ckpt_dir = run_dir / "checkpoints"
    t_start = time.perf_counter()
    loss_ema = None
    last_row: dict = history[-1] if history else {}

    def elapsed() -> float:
        return elapsed0 + time.perf_counter() - t_start

    def checkpoint():
        save_checkpoint(ckpt_dir / "last.pt", model=model, ema=ema, opt=opt, step=step, cfg=cfg, rng=rng,
                        history=history, elapsed_s=elapsed())

    def run_validation():
        nonlocal last_row
        row = {"step": step, "train_loss": float(loss_ema or float("nan")),
               "elapsed_min": elapsed() / 60, "lr": lr_at(step, cfg, progress_of(step, elapsed(), cfg)), **validate(ema, val_cache, cfg.val_frames)}
        if gval_cache is not None:
            row.update({f"gaussian_{k}": v for k, v in validate(ema, gval_cache, cfg.val_frames).items()})
        history.append(row)
        write_history(history, run_dir)
        last_row = row
        return row

    from vitlctl.console import LOG_EVERY_S, ProgressLog

    # a bar on a terminal; in a log one line every 10 s and one per validation
    # progress=False (tests): quiet; the validation rows still go to val.csv
    with ProgressLog("train", cfg.steps, live=None if progress else False,
                     every_s=LOG_EVERY_S if progress else math.inf) as bar:
        bar.update(step, "")
        while step < cfg.steps:
            progress_now = progress_of(step, elapsed(), cfg)
            if stop_after and step >= stop_after:
                break
            if progress_now >= 1.0:
                log(f"wall-clock budget of {cfg.max_minutes} min reached at step {step}")
                break
            model.train()
            for g in opt.param_groups:
                g["lr"] = lr_at(step, cfg, progress_now)
            batch = sample_batch(rng, cfg.batch_size, train_cache, gtrain_cache, cfg.gaussian_fraction,
                                 cfg.occluded_weight)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.bf16):
                out = model(batch.images, reduced=True)
            terms = loss_terms(out, batch)
            opt.zero_grad(set_to_none=True)
            terms["total"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
            opt.step()
            with torch.no_grad():
                d = cfg.ema_decay if step > cfg.warmup_steps else 0.0
                for pe, pm in zip(ema.parameters(), model.parameters()):
                    pe.mul_(d).add_(pm.detach(), alpha=1 - d)
                for be, bm in zip(ema.buffers(), model.buffers()):
                    be.copy_(bm)
            step += 1
            lv = float(terms["total"].detach())
            loss_ema = lv if loss_ema is None else 0.98 * loss_ema + 0.02 * lv
            final = f"refine{len(out['kp_stages']) - 1}" if out["kp_stages"] else "coarse"
            total = (max(step + 1, int(step / max(progress_of(step, elapsed(), cfg), 1e-6))) if cfg.max_minutes > 0
                     else None)
            bar.update(step, f"loss {loss_ema:.3f}  kp {float(terms[final].detach()):.2f} px  val "
                             f"{last_row.get('kp_err_px_median', float('nan')):.2f} px"
                             + (f" (Gaussian {last_row['gaussian_kp_err_px_median']:.2f} px)"
                                if "gaussian_kp_err_px_median" in last_row else ""), total=total)
            if step % cfg.val_every == 0 or step == cfg.steps:
                row = run_validation()
                if progress:
                    bar.note(step, f"validation: keypoints {row['kp_err_px_median']:.2f} px median, "
                                   f"{row.get('kp_err_px_p90', float('nan')):.2f} px p90"
                             + (f"; Gaussian {row['gaussian_kp_err_px_median']:.2f} px"
                                if "gaussian_kp_err_px_median" in row else ""))
            if step % cfg.checkpoint_every == 0 or step == cfg.steps:
                checkpoint()
                if cfg.keep_every and step % cfg.keep_every == 0:
                    import shutil

                    shutil.copy(ckpt_dir / "last.pt", ckpt_dir / f"step_{step:06d}.pt")
    if not history or history[-1]["step"] != step:
        run_validation()
    checkpoint()
    return last_row
