"""3D Gaussian Splatting models and the standard (INRIA) .ply layout: read, check, write.

A 3DGS .ply has one ``vertex`` element with float properties::

    x y z  nx ny nz  f_dc_0 f_dc_1 f_dc_2  f_rest_0 .. f_rest_{3(K-1)-1}  opacity  scale_0..2  rot_0..3

``f_rest`` is channel-major (all red coefficients 1..K-1, then green, then
blue), K = (degree + 1)^2 with degree 0..3 (0, 9, 24 or 45 ``f_rest``);
``opacity`` is stored as a logit (the model uses its sigmoid), ``scale_*`` as
logarithms (the model uses exp), ``rot_*`` as a quaternion (w, x, y, z), not
necessarily normalised.  ``nx ny nz`` are optional on read.

Every problem with a file raises ``PlyFormatError`` (a ``ConfigError``) whose
message is one line naming the file and the problem.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.special import expit

from vitlctl.config import ConfigError

SH_C0 = 0.28209479177387814
_REST_COUNTS = {0: 0, 9: 1, 24: 2, 45: 3}
_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2", "ushort": "u2",
    "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4",
    "double": "f8", "float64": "f8",
}
_REQUIRED = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
             "rot_0", "rot_1", "rot_2", "rot_3"]


class PlyFormatError(ConfigError):
    """A missing or malformed 3DGS .ply (one-line message naming the file)."""


@dataclass(frozen=True)
class GaussianModel:
    """N 3D Gaussians in activated form (what the rasteriser uses), in the model's own frame.

    ``sh`` is (N, K, 3): ``sh[:, 0]`` is the DC term (``f_dc``), ``sh[:, k]`` for
    k >= 1 the higher bands in the usual 3DGS order.
    """

    means: np.ndarray  # (N, 3) float32
    scales: np.ndarray  # (N, 3) float32, standard deviations along the Gaussian's axes
    quats: np.ndarray  # (N, 4) float32, unit (w, x, y, z)
    opacities: np.ndarray  # (N,) float32 in (0, 1)
    sh: np.ndarray  # (N, K, 3) float32

    def __post_init__(self):
        n = len(self.means)
        for name, arr, shape in (("means", self.means, (n, 3)), ("scales", self.scales, (n, 3)),
                                 ("quats", self.quats, (n, 4)), ("opacities", self.opacities, (n,))):
            if arr.shape != shape:
                raise ValueError(f"GaussianModel.{name}: shape {arr.shape}, expected {shape}")
        if self.sh.ndim != 3 or self.sh.shape[0] != n or self.sh.shape[2] != 3 or self.sh.shape[1] not in (1, 4, 9, 16):
            raise ValueError(f"GaussianModel.sh: shape {self.sh.shape}, expected ({n}, 1|4|9|16, 3)")

    def __len__(self) -> int:
        return len(self.means)

    @property
    def sh_degree(self) -> int:
        return int(round(np.sqrt(self.sh.shape[1]))) - 1

    @staticmethod
    def from_rgb(means, scales, quats, opacities, rgb, sh_degree: int = 0) -> "GaussianModel":
        """Gaussians of view-independent colour ``rgb`` (higher SH bands zero)."""
        n = len(means)
        sh = np.zeros((n, (sh_degree + 1) ** 2, 3), dtype=np.float32)
        sh[:, 0] = (np.asarray(rgb, dtype=np.float64) - 0.5) / SH_C0
        q = np.asarray(quats, dtype=np.float64)
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        return GaussianModel(np.asarray(means, np.float32), np.asarray(scales, np.float32), q.astype(np.float32),
                             np.asarray(opacities, np.float32), sh)

    def covariances(self) -> np.ndarray:
        """(N, 3, 3) covariance R diag(s^2) R^T in the model frame (float64)."""
        w, x, y, z = (self.quats[:, i].astype(np.float64) for i in range(4))
        R = np.stack([
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ], 1)
        s2 = self.scales.astype(np.float64) ** 2
        return np.einsum("nij,nj,nkj->nik", R, s2, R)


# --------------------------------------------------------------------------- write


def write_ply(path: str | Path, model: GaussianModel) -> Path:
    """Write ``model`` as a binary little-endian INRIA-layout .ply."""
    path = Path(path)
    n, k = len(model), model.sh.shape[1]
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(3 * (k - 1))]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    data = np.empty((n, len(names)), dtype="<f4")
    data[:, 0:3] = model.means
    data[:, 3:6] = 0.0
    data[:, 6:9] = model.sh[:, 0]
    rest = model.sh[:, 1:].transpose(0, 2, 1).reshape(n, -1)  # channel-major
    data[:, 9 : 9 + rest.shape[1]] = rest
    o = 9 + rest.shape[1]
    op = np.clip(model.opacities.astype(np.float64), 1e-7, 1 - 1e-7)
    data[:, o] = np.log(op / (1 - op))
    data[:, o + 1 : o + 4] = np.log(model.scales)
    data[:, o + 4 : o + 8] = model.quats
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    header += [f"property float {name}" for name in names]
    header.append("end_header")
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(data.tobytes())
    return path


# --------------------------------------------------------------------------- read


def _fail(path: Path, problem: str):
    raise PlyFormatError(f"{path}: {problem}")


def _read_header(path: Path, fh) -> tuple[str, list[tuple[str, int, list[tuple[str, str]]]]]:
    first = fh.readline()
    if first.strip() != b"ply":
        _fail(path, "not a PLY file (it does not start with the line 'ply')")
    fmt = None
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    for _ in range(10000):
        raw = fh.readline()
        if not raw:
            _fail(path, "PLY header has no end_header line")
        line = raw.decode("ascii", errors="replace").strip()
        if not line or line.startswith(("comment", "obj_info")):
            continue
        words = line.split()
        if words[0] == "end_header":
            break
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3:
            try:
                elements.append((words[1], int(words[2]), []))
            except ValueError:
                _fail(path, f"bad element line {line!r}")
        elif words[0] == "property" and elements:
            if words[1] == "list":
                elements[-1][2].append((words[-1], "list"))
            elif len(words) == 3 and words[1] in _TYPES:
                elements[-1][2].append((words[2], _TYPES[words[1]]))
            else:
                _fail(path, f"bad property line {line!r}")
        else:
            _fail(path, f"unexpected header line {line!r}")
    else:
        _fail(path, "PLY header has no end_header line")
    if fmt not in ("binary_little_endian", "binary_big_endian", "ascii"):
        _fail(path, f"unsupported PLY format {fmt!r}")
    return fmt, elements


def read_ply(path: str | Path) -> GaussianModel:
    """Load and check a 3DGS .ply (see the module doc for the layout)."""
    path = Path(path)
    if not path.is_file():
        _fail(path, "no such file" if not path.exists() else "not a file")
    with open(path, "rb") as fh:
        fmt, elements = _read_header(path, fh)
        names = [e[0] for e in elements]
        if "vertex" not in names:
            _fail(path, "no 'vertex' element: not a 3DGS .ply")
        if names[0] != "vertex":
            _fail(path, "the 'vertex' element must come first")
        _, n, props = elements[0]
        if n <= 0:
            _fail(path, "the 'vertex' element is empty (0 Gaussians)")
        if any(t == "list" for _, t in props):
            _fail(path, "vertex has list properties: not a 3DGS .ply")
        pnames = [p for p, _ in props]
        missing = [p for p in _REQUIRED if p not in pnames]
        if missing:
            _fail(path, f"not a 3DGS .ply: missing vertex properties {', '.join(missing)}")
        rest = sorted((p for p in pnames if p.startswith("f_rest_")),
                      key=lambda s: int(s[7:]) if s[7:].isdigit() else -1)
        if len(rest) not in _REST_COUNTS:
            _fail(path, f"{len(rest)} f_rest_* properties; a 3DGS .ply has 0, 9, 24 or 45 (SH degree 0-3)")
        if rest != [f"f_rest_{i}" for i in range(len(rest))]:
            _fail(path, "f_rest_* properties are not numbered 0.. without gaps")
        if fmt == "ascii":
            try:
                table = np.loadtxt(fh, dtype=np.float64, max_rows=n, ndmin=2)
            except ValueError as exc:
                _fail(path, f"bad ASCII vertex data ({str(exc).splitlines()[0]})")
            if table.shape != (n, len(props)):
                _fail(path, f"ASCII vertex data has shape {table.shape}, expected ({n}, {len(props)})")
            cols = {p: table[:, i] for i, p in enumerate(pnames)}
        else:
            end = "<" if fmt == "binary_little_endian" else ">"
            dtype = np.dtype([(p, end + t) for p, t in props])
            raw = fh.read(n * dtype.itemsize)
            if len(raw) < n * dtype.itemsize:
                _fail(path, f"file ends after {len(raw) // dtype.itemsize} of {n} vertices")
            rec = np.frombuffer(raw, dtype=dtype, count=n)
            cols = {p: rec[p] for p in pnames}

    def stack(keys):
        return np.stack([np.asarray(cols[k], dtype=np.float64) for k in keys], axis=1)

    used = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", *rest, "opacity", "scale_0", "scale_1", "scale_2",
            "rot_0", "rot_1", "rot_2", "rot_3"]
    values = stack(used)
    bad = ~np.isfinite(values)
    if bad.any():
        rows = np.flatnonzero(bad.any(axis=1))
        col = used[int(np.flatnonzero(bad[rows[0]])[0])]
        _fail(path, f"{len(rows)} of {n} Gaussians have NaN or infinite values (first: vertex {rows[0]}, {col})")
    quats = stack(["rot_0", "rot_1", "rot_2", "rot_3"])
    qn = np.linalg.norm(quats, axis=1)
    if (qn < 1e-12).any():
        _fail(path, f"vertex {int(np.flatnonzero(qn < 1e-12)[0])} has a zero rotation quaternion")
    log_scales = stack(["scale_0", "scale_1", "scale_2"])
    if (log_scales > 30).any():
        _fail(path, f"vertex {int(np.flatnonzero((log_scales > 30).any(axis=1))[0])} has a scale above e^30")
    degree = _REST_COUNTS[len(rest)]
    k = (degree + 1) ** 2
    sh = np.empty((n, k, 3), dtype=np.float32)
    sh[:, 0] = stack(["f_dc_0", "f_dc_1", "f_dc_2"])
    if k > 1:
        sh[:, 1:] = stack(rest).reshape(n, 3, k - 1).transpose(0, 2, 1)
    opacity = expit(stack(["opacity"])[:, 0])
    return GaussianModel(
        means=stack(["x", "y", "z"]).astype(np.float32),
        scales=np.exp(log_scales).astype(np.float32),
        quats=(quats / qn[:, None]).astype(np.float32),
        opacities=opacity.astype(np.float32),
        sh=sh,
    )
