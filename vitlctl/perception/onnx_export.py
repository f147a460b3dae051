"""ONNX export of TNN-MO (``vitlctl export onnx``), checked against the torch model with onnxruntime.

The exported graph takes the full frame as float32 ``(1, 3, 480, 640)`` RGB in
[0, 255] (``frames``; the area downsampling and normalisation are inside) and
returns ``presence_logit`` (1, 7), ``kp`` (1, 6, 32, 2) normalised (u, v),
``vis_logit`` (1, 6, 32) and ``log_sigma`` (1, 6, 32): what
``TnnmoEstimator`` reads, so a deployment runtime (onnxruntime, TensorRT)
can replace the torch forward pass.  The legacy TorchScript-based exporter
(``dynamo=False``, opset 17: GridSample and LayerNormalization are native ops)
is used; it needs the ``onnx`` package only for the check.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from vitlctl.perception.model import FRAME_HEIGHT, FRAME_WIDTH, Tnnmo

OUTPUTS = ("presence_logit", "kp", "vis_logit", "log_sigma")
OPSET = 17


class _Exported(torch.nn.Module):
    def __init__(self, model: Tnnmo):
        super().__init__()
        self.model = model

    def forward(self, frames):
        out = self.model(frames)
        return tuple(out[k] for k in OUTPUTS)


def export_onnx(model: Tnnmo, path: str | Path) -> Path:
    """Write ``model`` (eval mode) as an ONNX graph with the fixed input (1, 3, 480, 640)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model.eval()
    dummy = torch.zeros(1, 3, FRAME_HEIGHT, FRAME_WIDTH)
    # The fused "fast path" kernels of nn.TransformerEncoderLayer / MultiheadAttention have no ONNX form:
    # trace the plain ops (the same maths) instead.
    fast = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        with torch.no_grad():
            # The wrapper must be in eval mode too: the exporter restores the wrapper's mode on the whole
            # tree afterwards, which would leave the model's BatchNorm in training mode.
            torch.onnx.export(_Exported(model).eval(), (dummy,), str(path), input_names=["frames"],
                              output_names=list(OUTPUTS), opset_version=OPSET, dynamo=False)
    finally:
        torch.backends.mha.set_fastpath_enabled(fast)
        model.eval()
    return path


def cached_export(model: Tnnmo, checkpoint: str | Path, cache_dir: str | Path | None = None) -> Path:
    """The ONNX graph of ``model`` (the weights of ``checkpoint``), exported once per checkpoint content (and per
    version of the model's code, this exporter and torch): in ``cache_dir`` (default ``$VITLCTL_CACHE`` or
    ``~/.cache/vitlctl``) under ``onnx/<sha256>.onnx``.
    The export is written beside and renamed, so a reader never sees half a file."""
    import hashlib
    import os

    import vitlctl.perception.model as model_code

    h = hashlib.sha256(Path(checkpoint).read_bytes())
    for code in (model_code.__file__, __file__):  # the graph holds the code's maths too (downsampling, outputs)
        h.update(Path(code).read_bytes())
    h.update(f"{torch.__version__} opset {OPSET}".encode())
    root = Path(cache_dir or os.environ.get("VITLCTL_CACHE") or Path.home() / ".cache" / "vitlctl")
    path = root / "onnx" / f"{h.hexdigest()[:16]}.onnx"
    if not path.exists():
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.onnx")
        try:
            export_onnx(model, tmp)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
    return path


def session(path: str | Path, threads: int = 0):
    """An onnxruntime CPU session of the exported graph; ``threads`` intra-op threads (0: onnxruntime's)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    if threads > 0:
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def torch_outputs(model: Tnnmo, frames: np.ndarray) -> dict[str, np.ndarray]:
    with torch.no_grad():
        out = model(torch.from_numpy(frames))
    return {k: out[k].numpy() for k in OUTPUTS}


def onnx_outputs(path: str | Path, frames: np.ndarray) -> dict[str, np.ndarray]:
    """Run the exported graph with onnxruntime (CPU)."""
    res = session(path, threads=2).run(list(OUTPUTS), {"frames": frames})
    return dict(zip(OUTPUTS, res))


def compare(model: Tnnmo, path: str | Path, frames: np.ndarray) -> dict[str, float]:
    """Largest absolute difference per output between torch and onnxruntime, keypoints also in pixels."""
    a = torch_outputs(model, frames)
    b = onnx_outputs(path, frames)
    diff = {k: float(np.max(np.abs(a[k] - b[k]))) for k in OUTPUTS}
    scale = np.array([FRAME_WIDTH, FRAME_HEIGHT])
    diff["kp_px"] = float(np.max(np.abs((a["kp"] - b["kp"]) * scale)))
    return diff


def sample_frames(n: int = 2, seed: int = 123) -> np.ndarray:
    """(n, 3, 480, 640) float32 rendered frames from the mission envelope, to check an export on."""
    from vitlctl.perception.data import MISSION_ENVELOPE, render_sample
    from vitlctl.config.renderer import MeshRendererConfig
    from vitlctl.render.mesh import MeshRenderer

    r = MeshRenderer(MeshRendererConfig())
    imgs = [render_sample(r, MISSION_ENVELOPE, seed, i).image for i in range(n)]
    return np.stack(imgs).transpose(0, 3, 1, 2).astype(np.float32)


def export_and_check(model: Tnnmo, path: str | Path, n_frames: int = 2, seed: int = 123) -> dict:
    """Export and compare on ``n_frames`` rendered frames, one at a time (the graph's batch is 1)."""
    path = export_onnx(model, path)
    frames = sample_frames(n_frames, seed)
    worst: dict[str, float] = {}
    for f in frames:
        d = compare(model, path, f[None])
        worst = {k: max(worst.get(k, 0.0), v) for k, v in d.items()}
    return {"path": str(path), "bytes": path.stat().st_size, "frames_checked": int(len(frames)), "max_abs_diff": worst}
