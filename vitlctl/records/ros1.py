"""Our messages in ROS 1's binary serialisation (MCAP ``ros1`` encoding, ``ros1msg`` schema), written and read back.

The flight's 200 Hz topics (truth, IMU, estimate, desired, command, motion
capture) are most of a log.  As JSON a message was 157 (IMU) to 851 bytes (the
estimate) and two orjson calls (the flight's, the writer's); in ROS 1's
serialisation it is packed little-endian fields, 64 to 320 bytes, encoded by
one generated function (~1 us) and handed to the MCAP writer as it is.  NaN
and infinities survive (JSON writes both as null).  Foxglove decodes ``ros1``
channels from the schema text alone, with no ROS installed.

The schema is derived from a message dataclass's fields: ``float`` ->
``float64``, ``int`` -> ``int64``, ``bool`` -> ``bool``, ``str`` -> ``string``,
an array -> ``float64[]`` (a uint32 count, then the values), with its shape as
the first message had it in a ``# shape`` comment, so the reader gives back
``R`` as 3x3.  A type with any other field (``Status``'s dict, ``Image``'s
pixels) has no schema here and stays JSON.  ``parse_schema`` reads the text
back: a log is decoded from what it carries, not from this version's classes.
"""

from __future__ import annotations

import dataclasses
import keyword
import math
import re
import struct

import numpy as np

SCHEMA_PREFIX = "vitlctl/"  # schema names of our ros1 topics: the reader decodes these, and only these
_KINDS = {"float": "float64", "int": "int64", "bool": "bool", "str": "string", "np.ndarray": "float64[]",
          "ndarray": "float64[]"}
_FIELD = re.compile(r"^(float64\[\]|float64|int64|bool|string) ([A-Za-z_][A-Za-z0-9_]*)(?:\s*# shape ([0-9 ]*))?$")
_D, _Q, _B, _I = (struct.Struct(f) for f in ("<d", "<q", "<?", "<I"))


class SchemaError(ValueError):
    """A ``ros1msg`` schema text this module did not write (or that was damaged)."""


@dataclasses.dataclass(frozen=True)
class Field:
    name: str
    kind: str  # float64, int64, bool, string, float64[]
    shape: tuple[int, ...] = ()  # an array's shape, where it has more than one axis (else (): flat, any length)


def fields_of(cls: type, sample) -> tuple[Field, ...] | None:
    """The schema fields of a message dataclass, shapes taken from ``sample`` (one of its messages); ``None`` when
    a field has no binary form here (the type stays JSON)."""
    if not dataclasses.is_dataclass(cls):
        return None
    out = []
    for f in dataclasses.fields(cls):
        tp = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        kind = _KINDS.get(tp)
        if kind is None or keyword.iskeyword(f.name):
            return None
        shape: tuple[int, ...] = ()
        if kind == "float64[]":
            try:
                a = np.asarray(getattr(sample, f.name), dtype=np.float64)
            except (TypeError, ValueError):
                return None
            shape = tuple(int(s) for s in a.shape) if a.ndim > 1 else ()
        out.append(Field(f.name, kind, shape))
    return tuple(out)


def schema_text(fields: tuple[Field, ...]) -> str:
    """The ``ros1msg`` definition of ``fields`` (one line each; arrays of more than one axis carry their shape)."""
    lines = []
    for f in fields:
        shape = f" # shape {' '.join(str(s) for s in f.shape)}" if f.shape else ""
        lines.append(f"{f.kind} {f.name}{shape}")
    return "\n".join(lines) + "\n"


def parse_schema(text: str) -> tuple[Field, ...]:
    """The fields of a ``schema_text`` (``SchemaError`` for a line it does not write)."""
    out = []
    for line in text.splitlines():
        line = line.strip()
        if not line:
            continue
        m = _FIELD.match(line)
        if m is None:
            raise SchemaError(f"not a vitlctl ros1 field: {line[:60]!r}")
        kind, name, shape = m.groups()
        dims = tuple(int(s) for s in shape.split()) if shape else ()
        out.append(Field(name, kind, dims))
    if not out:
        raise SchemaError("an empty schema")
    return tuple(out)


def make_encoder(fields: tuple[Field, ...], sample=None):
    """``encode(msg) -> bytes`` for messages with these fields: one generated function (a loop over the fields
    costs twice as much at 200 Hz).  Arrays go as float64 whatever their dtype.  With a ``sample`` message, arrays
    that are float64 and of the sample's sizes take a fast path (their counts packed once, no conversion: 1.0
    against 1.8 us for a ``State``).  A field that does not fit its kind raises (TypeError, ValueError,
    struct.error, AttributeError): the caller writes that message as JSON."""
    env = {"_d": _D.pack, "_q": _Q.pack, "_b": _B.pack, "_I": _I.pack, "_a": np.asarray, "_f8": np.float64,
           "_F8": np.dtype(np.float64)}
    body, parts, fast, checks = [], [], [], []
    for k, f in enumerate(fields):
        if f.kind == "float64":
            parts.append(f"_d(m.{f.name})")
            fast.append(f"_d(m.{f.name})")
        elif f.kind == "int64":
            parts.append(f"_q(m.{f.name})")
            fast.append(f"_q(m.{f.name})")
        elif f.kind == "bool":
            parts.append(f"_b(m.{f.name})")
            fast.append(f"_b(m.{f.name})")
        elif f.kind == "string":
            body.append(f"    s{k} = m.{f.name}.encode()")
            parts += [f"_I(len(s{k}))", f"s{k}"]
            fast += [f"_I(len(s{k}))", f"s{k}"]
        else:
            body.append(f"    a{k} = _a(m.{f.name}, _f8)")
            parts += [f"_I(a{k}.size)", f"a{k}.tobytes()"]
            if sample is not None:
                n = int(np.asarray(getattr(sample, f.name), dtype=np.float64).size)
                env[f"_c{k}"] = _I.pack(n)
                checks.append(f"r{k}.dtype == _F8 and r{k}.size == {n}")  # == : numba's float64 is equal, not the same object
                fast += [f"_c{k}", f"r{k}.tobytes()"]
    src = "def encode(m):\n"
    if sample is not None:
        arrays = [(k, f) for k, f in enumerate(fields) if f.kind == "float64[]"]
        strings = "".join(f"        s{k} = m.{f.name}.encode()\n" for k, f in enumerate(fields) if f.kind == "string")
        src += ("    try:\n" + "".join(f"        r{k} = m.{f.name}\n" for k, f in arrays)
                + (f"        if {' and '.join(checks)}:\n" if checks else "        if True:\n")
                + strings.replace("        ", "            ")
                + f"            return b''.join(({', '.join(fast)},))\n"
                + "    except AttributeError:\n        pass\n")
    src += "\n".join(body) + ("\n" if body else "") + f"    return b''.join(({', '.join(parts)},))\n"
    exec(compile(src, "<vitlctl.records.ros1>", "exec"), env)  # noqa: S102 - source built from checked identifiers
    return env["encode"]


def _misfit(exc: Exception):
    raise ValueError(f"does not fit its schema ({exc})") from None


def _past(extra: int):
    raise ValueError(f"{extra} bytes past its schema's fields" if extra > 0 else "cut short of its schema's fields")


def make_decoder(fields: tuple[Field, ...]):
    """``decode(data) -> dict`` (arrays as numpy arrays in their written shape; ``ValueError`` for data that does
    not fit the schema): one generated function, as the encoder.  Field names come from a file: they are used
    only as the dict's keys (``parse_schema`` let through identifiers alone), the function's locals are its own."""
    env = {"_d": _D.unpack_from, "_q": _Q.unpack_from, "_b": _B.unpack_from, "_I": _I.unpack_from,
           "_fb": np.frombuffer, "_f8": np.dtype("<f8"), "_serr": struct.error, "_misfit": _misfit, "_past": _past}
    body = []
    for k, f in enumerate(fields):
        if f.kind == "float64":
            body.append(f"v{k}, = _d(data, o); o += 8")
        elif f.kind == "int64":
            body.append(f"v{k}, = _q(data, o); o += 8")
        elif f.kind == "bool":
            body.append(f"v{k}, = _b(data, o); o += 1")
        elif f.kind == "string":
            body += ["n, = _I(data, o); o += 4", f"v{k} = bytes(data[o:o + n]).decode(); o += n"]
        else:
            body += ["n, = _I(data, o); o += 4", f"v{k} = _fb(data, _f8, n, o); o += 8 * n"]
            if f.shape:
                body.append(f"if n == {math.prod(f.shape)}: v{k} = v{k}.reshape({f.shape!r})")
    src = ("def decode(data):\n    o = 0\n    try:\n" + "".join(f"        {line}\n" for line in body)
           + "    except (_serr, UnicodeDecodeError, ValueError) as exc:\n        _misfit(exc)\n"
           + "    if o != len(data):\n        _past(len(data) - o)\n"
           + "    return {" + ", ".join(f"{f.name!r}: v{k}" for k, f in enumerate(fields)) + "}\n")
    exec(compile(src, "<vitlctl.records.ros1 decoder>", "exec"), env)  # noqa: S102 - locals of its own, names as keys
    decode = env["decode"]
    decode.fields = fields  # the reader decodes a whole topic at once from these (``columns``)
    return decode


def columns(fields: tuple[Field, ...], payloads: list) -> dict[str, np.ndarray] | None:
    """A topic's messages decoded at once: ``{field: array stacked over messages}`` (arrays in their written shape
    after the message axis), from one structured view of the payloads joined.  ``None`` where that does not hold:
    a string field, payloads of different sizes, or array lengths that change (decode them one by one)."""
    if not payloads or any(f.kind == "string" for f in fields):
        return None
    first = make_decoder(fields)(payloads[0])  # ValueError if it does not fit: the caller decodes one by one
    spec, counts = [], []
    for f in fields:
        if f.kind == "float64[]":
            n = len(first[f.name].reshape(-1))
            spec += [(f"{f.name}\0n", "<u4"), (f.name, "<f8", (n,))]
            counts.append((f"{f.name}\0n", n))
        else:
            spec.append((f.name, {"float64": "<f8", "int64": "<i8", "bool": "u1"}[f.kind]))
    dtype = np.dtype(spec)
    size = len(payloads[0])
    if dtype.itemsize != size or any(len(p) != size for p in payloads):
        return None
    rec = np.frombuffer(b"".join(payloads), dtype=dtype)
    if any(not np.all(rec[c] == n) for c, n in counts):
        return None
    out = {}
    for f in fields:
        col = rec[f.name]
        if f.kind == "bool":
            col = col != 0
        elif f.kind == "float64[]" and f.shape and col.shape[1] == math.prod(f.shape):
            col = col.reshape(len(rec), *f.shape)
        out[f.name] = np.array(col)  # its own memory, not a view of the joined bytes
    return out
