"""3D Gaussian Splatting models and the standard (INRIA) .ply layout: read, check, write.

A 3DGS .ply has one ``vertex`` element with float properties::

    x y z  nx ny nz  f_dc_0 f_dc_1 f_dc_2  f_rest_0 .. f_rest_{3(K-1)-1}  opacity  scale_0..2  rot_0..3

``f_rest`` is channel-major (all red coefficients 1..K-1, then green, then
blue), K = (degree + 1)^2 with degree 0..3 (0, 9, 24 or 45 ``f_rest``);
``opacity`` is stored as a logit (the model uses its sigmoid), ``scale_*`` as
logarithms (the model uses exp), ``rot_*`` as a quaternion (w, x, y, z), not
necessarily normalised.  ``nx ny nz`` are optional on read.

Every problem with a file raises ``PlyFormatError`` (a ``ConfigError``) whose
message is one line naming the file and the problem: a malformed or oversized
header (64 KiB at most, 1 KiB a line), a duplicate or unknown property, a
vertex count above ``MAX_GAUSSIANS`` (``vitlctl.config.renderer``: 10 million)
or more than the file's size can hold, a short body, NaN, infinite or
out-of-float32 values, a zero quaternion, a scale above e^30.  The count is
checked against the file's size before anything is allocated, so memory stays
a small multiple of the file.  ``check_ply`` runs the same checks in bounded
memory; config validation calls it for ``renderer.ply_path``.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.special import expit

from vitlctl.config import ConfigError
from vitlctl.config.renderer import MAX_GAUSSIANS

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

_HEADER_LINE_MAX = 1024  # bytes in one header line (a 3DGS header's longest is ~30)
_HEADER_MAX = 64 * 1024  # bytes of header in all (a degree-3 3DGS header is ~1.4 KiB)
_CHECK_ROWS = 1 << 14  # vertices per chunk when check_ply streams a binary body (~6 MB of work arrays)
_REST_NAME = re.compile(r"f_rest_(0|[1-9][0-9]*)\Z")
_FLOAT32_MAX = float(np.finfo(np.float32).max)


@dataclass(frozen=True)
class PlyLayout:
    """A 3DGS .ply's header, valid and backed by the file's size (``read_layout``)."""

    path: Path
    fmt: str  # ascii, binary_little_endian or binary_big_endian
    count: int  # vertices (Gaussians), 1 .. MAX_GAUSSIANS, and their body fits in the file
    props: tuple[tuple[str, str], ...]  # the vertex properties in file order: (name, numpy type code)
    body_offset: int  # bytes of header
    rest: tuple[str, ...]  # the f_rest_* properties in order

    @property
    def dtype(self) -> np.dtype:
        end = "<" if self.fmt == "binary_little_endian" else ">"
        return np.dtype([(p, end + t) for p, t in self.props])

    @property
    def used(self) -> list[str]:
        """The properties a GaussianModel is made of, in the order ``read_ply`` stacks them."""
        return ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", *self.rest, "opacity", "scale_0", "scale_1", "scale_2",
                "rot_0", "rot_1", "rot_2", "rot_3"]


def _fail(path: Path, problem: str):
    # a quoted line or value from the file may hold control characters: escaped, the message stays one line
    problem = "".join(c if c.isprintable() else repr(c)[1:-1] for c in problem)
    raise PlyFormatError(f"{path}: {problem}")


def _show(line: str) -> str:
    return repr(line if len(line) <= 60 else line[:57] + "...")


def _read_header(path: Path, fh) -> tuple[str | None, list[tuple[str, int, list[tuple[str, str]]]], int]:
    """``(format, [(element, count, [(property, type code or 'list')])], header bytes)``; reads at most 64 KiB."""
    first = fh.readline(_HEADER_LINE_MAX + 1)
    if first.strip() != b"ply":
        _fail(path, "not a PLY file (it does not start with the line 'ply')")
    used = len(first)
    fmt = None
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    lineno = 1
    while True:
        raw = fh.readline(_HEADER_LINE_MAX + 1)
        lineno += 1
        if not raw:
            _fail(path, "PLY header has no end_header line")
        used += len(raw)
        if len(raw) > _HEADER_LINE_MAX:
            _fail(path, f"header line {lineno} is longer than {_HEADER_LINE_MAX} bytes")
        if used > _HEADER_MAX:
            _fail(path, f"PLY header has no end_header line in its first {_HEADER_MAX // 1024} KiB")
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            _fail(path, f"header line {lineno} is not ASCII text")
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "end_header":
            break
        if words[0] == "format":
            if len(words) != 3:
                _fail(path, f"bad format line {_show(line)} (format <ascii|binary_little_endian|binary_big_endian> "
                            f"1.0)")
            if fmt is not None:
                _fail(path, "PLY header has two format lines")
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3 or not words[2].isdigit():
                _fail(path, f"bad element line {_show(line)} (element <name> <count>)")
            if any(e[0] == words[1] for e in elements):
                _fail(path, f"PLY header has two elements named {words[1]!r}")
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            if not elements:
                _fail(path, f"property line {_show(line)} comes before any element line")
            shape_ok = len(words) == 5 if words[1:2] == ["list"] else len(words) == 3
            if not shape_ok:
                _fail(path, f"bad property line {_show(line)} (property <type> <name>, or property list <count type> "
                            f"<item type> <name>)")
            unknown = [w for w in words[1:-1] if w != "list" and w not in _TYPES]
            if unknown:
                _fail(path, f"unknown property type {unknown[0]!r} in {_show(line)} (char, uchar, short, ushort, int, "
                            f"uint, float, double or their int8 .. float64 names)")
            prop = (words[4], "list") if words[1] == "list" else (words[2], _TYPES[words[1]])
            element, _, props = elements[-1]
            if any(p == prop[0] for p, _ in props):
                _fail(path, f"element {element!r} has the property {prop[0]!r} twice")
            props.append(prop)
        else:
            _fail(path, f"unexpected header line {_show(line)}")
    return fmt, elements, used


def read_layout(path: str | Path) -> PlyLayout:
    """Read and check a 3DGS .ply's header, and that the body it declares fits in the file; reads no body.

    The vertex count is refused above ``MAX_GAUSSIANS`` and wherever the
    vertices cannot fit in the bytes after the header (binary: count x row
    size; ASCII: at least two bytes a value), so nothing later allocates by a
    count that the file's size does not back.
    """
    path = Path(path)
    if not path.is_file():
        _fail(path, "no such file" if not path.exists() else "not a file")
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            fmt, elements, offset = _read_header(path, fh)
    except OSError as exc:
        _fail(path, f"cannot read it ({exc.strerror or exc})")
    if fmt not in ("binary_little_endian", "binary_big_endian", "ascii"):
        _fail(path, f"unsupported PLY format {fmt!r}")
    names = [e[0] for e in elements]
    if "vertex" not in names:
        _fail(path, "no 'vertex' element: not a 3DGS .ply")
    if names[0] != "vertex":
        _fail(path, "the 'vertex' element must come first")
    _, n, props = elements[0]
    if n <= 0:
        _fail(path, "the 'vertex' element is empty (0 Gaussians)")
    if n > MAX_GAUSSIANS:
        _fail(path, f"{n} Gaussians, more than the {MAX_GAUSSIANS} vitlctl loads (MAX_GAUSSIANS)")
    if any(t == "list" for _, t in props):
        _fail(path, "vertex has list properties: not a 3DGS .ply")
    pnames = [p for p, _ in props]
    missing = [p for p in _REQUIRED if p not in pnames]
    if missing:
        _fail(path, f"not a 3DGS .ply: missing vertex properties {', '.join(missing)}")
    rest = [p for p in pnames if p.startswith("f_rest_")]
    if len(rest) not in _REST_COUNTS:
        _fail(path, f"{len(rest)} f_rest_* properties; a 3DGS .ply has 0, 9, 24 or 45 (SH degree 0-3)")
    if any(not _REST_NAME.match(p) for p in rest) or sorted(int(p[7:]) for p in rest) != list(range(len(rest))):
        _fail(path, "f_rest_* properties are not numbered 0.. without gaps")
    body = size - offset
    if fmt == "ascii":
        least = 2 * len(props)  # a value takes a character and a separator at least
        if n * least - 1 > body:
            _fail(path, f"file ends after at most {(body + 1) // least} of {n} vertices")
    else:
        row = np.dtype([(p, t) for p, t in props]).itemsize
        if n * row > body:
            _fail(path, f"file ends after {body // row} of {n} vertices")
    return PlyLayout(path, fmt, n, tuple(props), offset, tuple(f"f_rest_{i}" for i in range(len(rest))))


def _read_rows(fh, layout: PlyLayout, start: int, count: int) -> dict[str, np.ndarray]:
    """Vertices ``start .. start + count`` of a binary body, by property (views of one buffer)."""
    dtype = layout.dtype
    fh.seek(layout.body_offset + start * dtype.itemsize)
    raw = fh.read(count * dtype.itemsize)  # the layout checked that the file holds them
    if len(raw) < count * dtype.itemsize:  # ... unless it shrank since
        _fail(layout.path, f"file ends after {start + len(raw) // dtype.itemsize} of {layout.count} vertices")
    rec = np.frombuffer(raw, dtype=dtype, count=count)
    return {p: rec[p] for p, _ in layout.props}


def _read_ascii(fh, layout: PlyLayout) -> dict[str, np.ndarray]:
    fh.seek(layout.body_offset)
    n, width = layout.count, len(layout.props)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data": the shape check says it better
            table = np.loadtxt(fh, dtype=np.float64, max_rows=n, ndmin=2, comments=None)
    except ValueError as exc:  # also UnicodeDecodeError
        why = (str(exc).splitlines() or [type(exc).__name__])[0].split("; use `usecols`")[0]
        _fail(layout.path, f"bad ASCII vertex data ({why})")
    if table.shape != (n, width):
        _fail(layout.path, f"ASCII vertex data has shape {table.shape}, expected ({n}, {width})")
    return {p: table[:, i] for i, (p, _) in enumerate(layout.props)}


class _ValueCheck:
    """The checks on the values of a body read in chunks (each problem reported at its first vertex)."""

    def __init__(self, layout: PlyLayout):
        self.layout = layout
        self.used = layout.used
        self.bad_rows = 0
        self.first_bad: tuple[int, str] | None = None
        self.first_huge: tuple[int, str, float] | None = None
        self.zero_quat: int | None = None
        self.big_scale: int | None = None

    def add(self, cols: dict[str, np.ndarray], start: int) -> np.ndarray:
        """Check vertices ``start ..`` (their columns); returns them as one float64 array in ``used`` order.

        Memory: that array and a few boolean masks of its shape (no float temporaries of it)."""
        n = len(cols[self.used[0]])
        values = np.empty((n, len(self.used)), dtype=np.float64)
        for i, k in enumerate(self.used):
            values[:, i] = cols[k]
        finite = np.isfinite(values)
        rows = np.flatnonzero(~finite.all(axis=1))
        if rows.size:
            self.bad_rows += rows.size
            if self.first_bad is None:
                self.first_bad = (start + int(rows[0]), self.used[int(np.flatnonzero(~finite[rows[0]])[0])])
        huge = ((values > _FLOAT32_MAX) | (values < -_FLOAT32_MAX)) & finite  # a double float32 cannot hold
        if self.first_huge is None and huge.any():
            r = int(np.flatnonzero(huge.any(axis=1))[0])
            c = int(np.flatnonzero(huge[r])[0])
            self.first_huge = (start + r, self.used[c], float(values[r, c]))
        tail = np.where(finite[:, -7:] & ~huge[:, -7:], values[:, -7:], 0.0)  # scale_0..2, rot_0..3
        qn = np.linalg.norm(tail[:, 3:], axis=1)
        if self.zero_quat is None and (qn < 1e-12).any():
            self.zero_quat = start + int(np.flatnonzero(qn < 1e-12)[0])
        big = (tail[:, :3] > 30).any(axis=1)
        if self.big_scale is None and big.any():
            self.big_scale = start + int(np.flatnonzero(big)[0])
        return values

    def raise_if_bad(self) -> None:
        path, n = self.layout.path, self.layout.count
        if self.first_bad is not None:
            r, col = self.first_bad
            _fail(path, f"{self.bad_rows} of {n} Gaussians have NaN or infinite values (first: vertex {r}, {col})")
        if self.first_huge is not None:
            r, col, v = self.first_huge
            _fail(path, f"vertex {r} has {col} = {v:.3g}, beyond the float32 range")
        if self.zero_quat is not None:
            _fail(path, f"vertex {self.zero_quat} has a zero rotation quaternion")
        if self.big_scale is not None:
            _fail(path, f"vertex {self.big_scale} has a scale above e^30")


def read_ply(path: str | Path) -> GaussianModel:
    """Load and check a 3DGS .ply (see the module doc for the layout and the limits).

    Memory: the file's body once, its values as float64, a few boolean masks
    and the model (peak ~3.8 x the file: 0.94 GB for 1 M degree-3 Gaussians);
    every array is sized by a vertex count that ``read_layout`` checked against
    the file's size.
    """
    layout = read_layout(path)
    try:
        with open(layout.path, "rb") as fh:
            cols = _read_ascii(fh, layout) if layout.fmt == "ascii" else _read_rows(fh, layout, 0, layout.count)
    except OSError as exc:
        _fail(layout.path, f"cannot read it ({exc.strerror or exc})")
    check = _ValueCheck(layout)
    values = check.add(cols, 0)
    del cols
    check.raise_if_bad()
    n, r = layout.count, len(layout.rest)
    k = (_REST_COUNTS[r] + 1) ** 2
    sh = np.empty((n, k, 3), dtype=np.float32)
    sh[:, 0] = values[:, 3:6]
    if k > 1:
        sh[:, 1:] = values[:, 6 : 6 + r].reshape(n, 3, k - 1).transpose(0, 2, 1)
    o = 6 + r  # opacity, scale_0..2, rot_0..3
    quats = values[:, o + 4 : o + 8]
    return GaussianModel(
        means=values[:, 0:3].astype(np.float32),
        scales=np.exp(values[:, o + 1 : o + 4]).astype(np.float32),
        quats=(quats / np.linalg.norm(quats, axis=1, keepdims=True)).astype(np.float32),
        opacities=expit(values[:, o]).astype(np.float32),
        sh=sh,
    )


_CHECKED: dict[tuple, str | None] = {}  # (path, size, mtime) -> the problem check_ply found (None: none)


def check_ply(path: str | Path) -> PlyLayout:
    """Everything ``read_ply`` checks, in bounded memory: the header, then the body in chunks of 16384 vertices
    (an ASCII body at once).  Raises ``PlyFormatError``.

    Config validation calls it (``renderer.ply_path``), so a bad file fails at
    start; the outcome is kept per (path, size, modification time), so a sweep
    validating the same file for every job reads it once.
    """
    layout = read_layout(path)
    st = layout.path.stat()
    key = (str(layout.path.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _CHECKED:
        try:
            check = _ValueCheck(layout)
            with open(layout.path, "rb") as fh:
                if layout.fmt == "ascii":
                    check.add(_read_ascii(fh, layout), 0)
                else:
                    for start in range(0, layout.count, _CHECK_ROWS):
                        check.add(_read_rows(fh, layout, start, min(_CHECK_ROWS, layout.count - start)), start)
            check.raise_if_bad()
            problem = None
        except PlyFormatError as exc:
            problem = str(exc)
        except OSError as exc:
            problem = f"{layout.path}: cannot read it ({exc.strerror or exc})"
        while len(_CHECKED) >= 32:
            _CHECKED.pop(next(iter(_CHECKED)))
        _CHECKED[key] = problem
    if _CHECKED[key] is not None:
        raise PlyFormatError(_CHECKED[key])
    return layout
