"""3DGS .ply files from outside: every malformed header or body is one ``PlyFormatError`` line naming the file,
memory stays a small multiple of the file's size, and a bad ``renderer.ply_path`` fails config validation."""

import itertools
import tracemalloc

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from vitlctl.config import ConfigError, load
from vitlctl.config.renderer import MAX_GAUSSIANS
from vitlctl.render.ply import GaussianModel, PlyFormatError, check_ply, read_layout, read_ply, write_ply

FULL = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
        "rot_0", "rot_1", "rot_2", "rot_3"]


def header_lines(n: int, props=FULL, fmt: str = "binary_little_endian", kind: str = "float") -> list[str]:
    return ["ply", f"format {fmt} 1.0", f"element vertex {n}", *[f"property {kind} {p}" for p in props], "end_header"]


def rows(n: int = 3) -> np.ndarray:
    d = np.zeros((n, len(FULL)), np.float32)
    d[:, FULL.index("rot_0")] = 1.0
    d[:, 0] = np.arange(n)
    return d


def binary_ply(lines: list[str], data: np.ndarray) -> bytes:
    return ("\n".join(lines) + "\n").encode() + np.asarray(data, "<f4").tobytes()


def ascii_ply(lines: list[str], data: np.ndarray) -> bytes:
    return ("\n".join(lines) + "\n" + "\n".join(" ".join(f"{v:g}" for v in r) for r in data) + "\n").encode()


GOOD = binary_ply(header_lines(3), rows())
GOOD_ASCII = ascii_ply(header_lines(3, fmt="ascii"), rows())


def one_line_error(path, fn=read_ply) -> str:
    with pytest.raises(PlyFormatError) as info:
        fn(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg and isinstance(info.value, ConfigError)
    return msg.removeprefix(f"{path}: ")


# --------------------------------------------------------------------------- the audit's files, and their kin

HEAD = "\n".join(header_lines(3)[:-1])  # everything up to end_header


@pytest.mark.parametrize("name,data,problem", [
    ("bare_property", GOOD.replace(b"property float y\n", b"property\n"),
     "bad property line 'property' (property <type> <name>, or property list <count type> <item type> <name>)"),
    ("duplicate", GOOD.replace(b"property float y\n", b"property float x\n"),
     "element 'vertex' has the property 'x' twice"),
    ("unknown_type", GOOD.replace(b"property float y\n", b"property half y\n"),
     "unknown property type 'half' in 'property half y' (char, uchar, short, ushort, int, uint, float, double or "
     "their int8 .. float64 names)"),
    ("huge_count", GOOD.replace(b"element vertex 3", b"element vertex 9000000"),
     "file ends after 3 of 9000000 vertices"),
    ("above_max", GOOD.replace(b"element vertex 3", f"element vertex {MAX_GAUSSIANS + 1}".encode()),
     f"{MAX_GAUSSIANS + 1} Gaussians, more than the 10000000 vitlctl loads (MAX_GAUSSIANS)"),
    ("astronomic", GOOD.replace(b"element vertex 3", b"element vertex 18446744073709551616"),
     "18446744073709551616 Gaussians, more than the 10000000 vitlctl loads (MAX_GAUSSIANS)"),
    ("ascii_huge_count", GOOD_ASCII.replace(b"element vertex 3", b"element vertex 5000000"),
     "file ends after at most 3 of 5000000 vertices"),
    ("negative", GOOD.replace(b"element vertex 3", b"element vertex -3"),
     "bad element line 'element vertex -3' (element <name> <count>)"),
    ("before_element", b"ply\nformat ascii 1.0\nproperty float x\n", "property line 'property float x' comes before "
                                                                       "any element line"),
    ("two_formats", GOOD.replace(b"element vertex", b"format ascii 1.0\nelement vertex"),
     "PLY header has two format lines"),
    ("two_vertex", GOOD.replace(b"end_header", b"element vertex 1\nend_header"),
     "PLY header has two elements named 'vertex'"),
    ("not_ascii", GOOD.replace(b"property float z", "property float \u00e9".encode()),
     "header line 6 is not ASCII text"),
    ("long_line", GOOD.replace(b"ply\n", b"ply\ncomment " + b"a" * 2000 + b"\n"),
     "header line 2 is longer than 1024 bytes"),
    ("endless_header", (HEAD + "\n" + "comment padding\n" * 5000).encode(),
     "PLY header has no end_header line in its first 64 KiB"),
    ("rest_gap", GOOD.replace(b"property float opacity", b"".join(b"property float f_rest_%d\n" % i for i in
                                                                 [*range(8), 9]) + b"property float opacity"),
     "f_rest_* properties are not numbered 0.. without gaps"),
    ("rest_leading_zero", GOOD.replace(b"property float opacity", b"".join(b"property float f_rest_%s\n" % s for s in
                                       [b"00", *(str(i).encode() for i in range(1, 9))]) + b"property float opacity"),
     "f_rest_* properties are not numbered 0.. without gaps"),
    ("huge_double", ("\n".join(["ply", "format binary_little_endian 1.0", "element vertex 1", "property double x",
                                *[f"property float {p}" for p in FULL[1:]], "end_header"]) + "\n").encode()
     + np.float64(1e300).tobytes() + rows(1)[0, 1:].astype("<f4").tobytes(),
     "vertex 0 has x = 1e+300, beyond the float32 range"),
    ("ascii_word", GOOD_ASCII.replace(b"\n0 0 0", b"\n0 zero 0", 1), "bad ASCII vertex data (could not convert string "
                                                                       "'zero' to float64 at row 0, column 2.)"),
])
def test_malformed_files_are_one_line(tmp_path, name, data, problem):
    path = tmp_path / f"{name}.ply"
    path.write_bytes(data)
    assert one_line_error(path) == problem
    assert one_line_error(path, check_ply) == problem


def test_count_is_checked_against_the_file_size_before_reading(tmp_path):
    """A count the file cannot hold is refused by the header reader alone, whatever the count up to the maximum."""
    for n in (4, 1000, MAX_GAUSSIANS):
        path = tmp_path / f"n{n}.ply"
        path.write_bytes(GOOD.replace(b"element vertex 3", f"element vertex {n}".encode()))
        tracemalloc.start()
        try:
            assert one_line_error(path, read_layout) == f"file ends after 3 of {n} vertices"
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert peak < 256 * 1024  # the header and a message, not 56 bytes x 10 M vertices
    (tmp_path / "ok.ply").write_bytes(GOOD)
    layout = read_layout(tmp_path / "ok.ply")
    assert (layout.count, layout.body_offset, layout.dtype.itemsize) == (3, len(GOOD) - 3 * 56, 56)


def test_check_ply_streams_the_body_and_agrees_with_read_ply(tmp_path):
    """A body of 150 000 Gaussians (ten of check_ply's 16 384-vertex chunks): the NaNs in the last chunk are
    found with the same message and count as read_ply gives; check_ply's peak memory is under a third of read_ply's."""
    rng = np.random.default_rng(0)
    n = 150_000
    q = rng.normal(size=(n, 4))
    m = GaussianModel(rng.normal(size=(n, 3)).astype(np.float32), rng.uniform(0.01, 0.3, (n, 3)).astype(np.float32),
                      (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32),
                      rng.uniform(0.01, 0.99, n).astype(np.float32), np.zeros((n, 1, 3), np.float32))
    path = write_ply(tmp_path / "big.ply", m)
    peaks = []
    for fn in (check_ply, read_ply):
        tracemalloc.start()
        try:
            fn(path)
            peaks.append(tracemalloc.get_traced_memory()[1])
        finally:
            tracemalloc.stop()
    assert peaks[0] < peaks[1] / 3, peaks
    raw = bytearray(path.read_bytes())
    offset = read_layout(path).body_offset
    for vertex in (147_457, 149_999):  # both in the last chunk (147 456 = 9 x 16 384)
        at = offset + (vertex * 17 + 8) * 4  # f_dc_2 of that vertex (17 floats a vertex: x y z nx ny nz f_dc_0 ..)
        raw[at : at + 4] = np.float32(np.nan).tobytes()
    bad = tmp_path / "bad.ply"
    bad.write_bytes(bytes(raw))
    problem = "2 of 150000 Gaussians have NaN or infinite values (first: vertex 147457, f_dc_2)"
    assert one_line_error(bad, check_ply) == problem and one_line_error(bad) == problem


# --------------------------------------------------------------------------- fuzz

WORDS = ["ply", "format", "ascii", "binary_little_endian", "binary_big_endian", "1.0", "element", "vertex", "face",
         "property", "list", "uchar", "int", "float", "double", "half", "x", "y", "rot_0", "f_rest_0", "f_rest_01",
         "opacity", "end_header", "comment", "-1", "0", "3", "4", "10000000", "10000001", "99999999999999999999", "1e3",
         "\x00", "\xff", "é", ""]
COUNTS = st.one_of(st.integers(-5, 12), st.sampled_from([MAX_GAUSSIANS, MAX_GAUSSIANS + 1, 2**31, 2**63, 2**64]),
                   st.integers(0, 2**80))
LINE = st.lists(st.sampled_from(WORDS), min_size=0, max_size=6).map(" ".join)
VALUE = st.sampled_from([np.nan, np.inf, -np.inf, 0.0, -0.0, 1.0, 3.5e38, 1e30, -1e30, 31.0, 1e-45])

OPS = st.one_of(
    st.tuples(st.just("drop"), st.integers(0, 30)),
    st.tuples(st.just("dup"), st.integers(0, 30)),
    st.tuples(st.just("swap"), st.integers(0, 30), st.integers(0, 30)),
    st.tuples(st.just("line"), st.integers(0, 30), LINE),
    st.tuples(st.just("insert"), st.integers(0, 30), LINE),
    st.tuples(st.just("count"), COUNTS),
    st.tuples(st.just("type"), st.integers(0, 30), st.sampled_from(["uchar", "char", "short", "int", "double"])),
    st.tuples(st.just("value"), st.integers(0, 2), st.integers(0, len(FULL) - 1), VALUE),
    st.tuples(st.just("truncate"), st.integers(0, 400)),
    st.tuples(st.just("append"), st.binary(max_size=64)),
    st.tuples(st.just("flip"), st.integers(0, 400), st.integers(1, 255)),
)


def mutate(ascii_body: bool, ops) -> bytes:
    """A 3-vertex 3DGS .ply after ``ops``: header line edits, then value edits, then byte edits of the whole file."""
    lines = header_lines(3, fmt="ascii" if ascii_body else "binary_little_endian")
    data = rows().astype(np.float64)
    for op in ops:
        kind, *a = op
        k = a[0] % len(lines) if a and isinstance(a[0], int) and lines else 0
        if kind == "drop" and lines:
            del lines[k]
        elif kind == "dup" and lines:
            lines.insert(k, lines[k])
        elif kind == "swap" and lines:
            j = a[1] % len(lines)
            lines[k], lines[j] = lines[j], lines[k]
        elif kind == "line" and lines:
            lines[k] = a[1]
        elif kind == "insert":
            lines.insert(k, a[1])
        elif kind == "count":
            lines = [f"element vertex {a[0]}" if ln.startswith("element vertex") else ln for ln in lines]
        elif kind == "type" and lines and lines[k].startswith("property "):
            lines[k] = " ".join(["property", a[1], *lines[k].split()[2:]])
        elif kind == "value":
            data[a[0], a[1]] = a[2]
    props = [ln.split()[-1] for ln in lines if ln.startswith("property ") and len(ln.split()) == 3]
    width = len(props) if 0 < len(props) <= len(FULL) else len(FULL)
    body = data[:, :width]
    if ascii_body:
        text = "\n".join(" ".join(f"{v:g}" for v in r) for r in body)
        raw = ("\n".join(lines) + "\n").encode("utf-8") + text.encode()
    else:
        with np.errstate(over="ignore", invalid="ignore"):
            raw = ("\n".join(lines) + "\n").encode("utf-8") + body.astype("<f4").tobytes()
    raw = bytearray(raw)
    for op in ops:
        kind, *a = op
        if kind == "truncate":
            del raw[len(raw) - min(a[0], len(raw)):]
        elif kind == "append":
            raw += a[0]
        elif kind == "flip" and raw:
            raw[a[0] % len(raw)] ^= a[1]
    return bytes(raw)


_names = itertools.count()


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ascii_body=st.booleans(), ops=st.lists(OPS, min_size=1, max_size=5))
def test_fuzzed_files_load_or_fail_in_one_line_in_bounded_memory(tmp_path, ascii_body, ops):
    """Every mutation of a good file either loads as a valid model or raises one PlyFormatError line naming the
    file (check_ply with the same line); never another exception; the peak of traced memory stays under
    64 x the file's size + 64 KiB however large a count the header declares (up to 2^80)."""
    data = mutate(ascii_body, ops)
    path = tmp_path / f"f{next(_names)}.ply"  # a new name each time: check_ply keeps outcomes per path and mtime
    path.write_bytes(data)
    tracemalloc.start()
    try:
        try:
            model, problem = read_ply(path), None
        except PlyFormatError as exc:
            model, problem = None, str(exc)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= 64 * len(data) + 64 * 1024, (peak, len(data))
    if problem is not None:
        assert problem.startswith(f"{path}: ") and "\n" not in problem and len(problem) < 400
        with pytest.raises(PlyFormatError) as info:
            check_ply(path)
        assert str(info.value) == problem
        return
    check_ply(path)
    n = len(model)
    assert 1 <= n and n * 14 <= len(data)  # each vertex took at least 14 bytes of the file (14 uchar values)
    for arr in (model.means, model.scales, model.quats, model.opacities, model.sh):
        assert arr.dtype == np.float32 and np.isfinite(arr).all()
    assert np.allclose(np.linalg.norm(model.quats, axis=1), 1.0, atol=1e-5)
    assert ((model.opacities >= 0) & (model.opacities <= 1)).all() and (model.scales >= 0).all()


# --------------------------------------------------------------------------- at config validation


@pytest.fixture
def dup_ply(tmp_path):
    path = tmp_path / "dup.ply"
    path.write_bytes(GOOD.replace(b"property float y\n", b"property float x\n"))
    return path


def test_bad_ply_fails_config_validation_whatever_the_perception(dup_ply):
    """perception=oracle builds no renderer, so only validation can see the file before the GUI loads it."""
    for perception in ("oracle", "tnnmo"):
        with pytest.raises(ConfigError) as info:
            load([f"perception={perception}", "renderer=gaussian", f"renderer.ply_path={dup_ply}"])
        assert str(info.value) == f"renderer.ply_path: {dup_ply}: element 'vertex' has the property 'x' twice"


@pytest.mark.parametrize("command", ["config", "fly", "gui"])
def test_cli_commands_refuse_a_bad_ply_at_start(dup_ply, tmp_path, monkeypatch, command):
    from vitlctl.cli import app

    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, [command, "perception=oracle", "+mission=hover", "renderer=gaussian",
                                 f"renderer.ply_path={dup_ply}"])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert lines == [f"error: renderer.ply_path: {dup_ply}: element 'vertex' has the property 'x' twice"], r.output
    assert not (tmp_path / "runs").exists()
