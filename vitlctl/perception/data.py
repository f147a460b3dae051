"""Training and evaluation data for TNN-MO: camera poses over the mission envelope, rendered by the mesh or the
3D Gaussian Splatting renderer.

Frames follow ``vitlctl.frames``.  A sample is one camera frame rendered from a
body pose ``T_SB`` (the camera sits at ``T_SB * T_BC`` with the renderer
camera's extrinsic) with domain randomisation, together with every keypoint's
pixel (full 640x480 resolution, (0, 0) the centre of the top-left pixel) and
visibility.  Frame ``i`` of a data set with seed ``s`` is drawn from
``numpy.random.default_rng([s, i])``, so any frame can be re-rendered on its
own and a cache can be filled by several processes.  A data set names its
renderer (``CacheSpec.renderer``: ``"mesh"`` or ``"gaussian"``, the keys of
``vitlctl.config.renderer.SCHEMAS``), built with that option's default config
(the Gaussian one: the procedural ship as ``procedural_gaussians`` splats).

The cache (``runs/cache/perception/<key>/``, git-ignored) stores the frames
already reduced to the network's input resolution with the same 2x2 area
average the model applies to a full frame (``downsample``; the cache rounds it
to uint8, within half a grey level of what inference sees).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from vitlctl.frames import Pose
from vitlctl.perception.volume import FLIGHT_VOLUME, FlightVolume
from vitlctl.scene.ship import COMPONENTS, KEYPOINTS_PER_COMPONENT

N_COMPONENTS = len(COMPONENTS)
N_KEYPOINTS = KEYPOINTS_PER_COMPONENT
MIN_VISIBLE_FOR_PRESENCE = 4
"""A component counts as present in a frame when at least this many of its keypoints are visible."""


@dataclass(frozen=True)
class PoseEnvelope:
    """Uniform ranges of the body pose ``T_SB`` (ship frame S) that frames are drawn from.

    ``wild_fraction`` of the frames get a yaw anywhere in 360 deg and a pitch up
    to +-40 deg instead, so the network also sees frames with little or none of
    the ship (the "no object" query's positives).
    """

    x_m: tuple[float, float] = (-9.0, 1.5)
    y_m: tuple[float, float] = (-1.5, 1.5)
    z_m: tuple[float, float] = (0.1, 2.5)
    yaw_deg: tuple[float, float] = (-20.0, 20.0)
    roll_deg: tuple[float, float] = (-10.0, 10.0)
    pitch_deg: tuple[float, float] = (-10.0, 10.0)
    wild_fraction: float = 0.03

    def contains(self, T_SB: Pose, margin_m: float = 0.0, margin_deg: float = 0.0) -> bool:
        """Whether a body pose lies inside the ranges (the wild frames aside), widened by the margins."""
        from vitlctl.core import so3

        roll, pitch, yaw = np.degrees(so3.to_rpy(np.ascontiguousarray(T_SB.R, dtype=float)))
        vals = (T_SB.p[0], T_SB.p[1], T_SB.p[2], yaw, roll, pitch)
        ranges = (self.x_m, self.y_m, self.z_m, self.yaw_deg, self.roll_deg, self.pitch_deg)
        margins = (margin_m,) * 3 + (margin_deg,) * 3
        return all(lo - m <= v <= hi + m for v, (lo, hi), m in zip(vals, ranges, margins))

    @staticmethod
    def from_dict(d: dict) -> "PoseEnvelope":
        return PoseEnvelope(**{k: tuple(v) if isinstance(v, (list, tuple)) else v for k, v in d.items()})


@dataclass(frozen=True)
class EnvelopeUnion:
    """Several envelopes as one: a frame is drawn from part ``i`` with probability ``weights[i]`` (by the
    frame's own generator, so a data set stays a function of its seed), and a pose is inside when any part
    holds it."""

    parts: tuple  # of PoseEnvelope | volume.FlightVolume
    weights: tuple[float, ...]
    kind: str = "union"

    def __post_init__(self):
        if not self.parts or len(self.parts) != len(self.weights) or min(self.weights) < 0 or sum(self.weights) <= 0:
            raise ValueError(f"EnvelopeUnion: one non-negative weight per part, got {len(self.parts)} parts and "
                             f"weights {self.weights}")

    def pick(self, rng: np.random.Generator):
        """The part the next frame is drawn from."""
        w = np.asarray(self.weights, dtype=float)
        return self.parts[int(np.searchsorted(np.cumsum(w / w.sum()), rng.random(), side="right").clip(0, len(w) - 1))]

    def contains(self, T_SB: Pose, margin_m: float = 0.0, margin_deg: float = 0.0) -> bool:
        return any(p.contains(T_SB, margin_m, margin_deg) for p in self.parts)


def envelope_to_dict(env) -> dict:
    """The JSON-able dict a checkpoint, a cache or a report stores of an envelope (``envelope_from_dict``'s inverse)."""
    d = asdict(env)
    if isinstance(env, EnvelopeUnion):
        d["parts"] = [envelope_to_dict(p) for p in env.parts]
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def envelope_from_dict(d: dict) -> PoseEnvelope | FlightVolume | EnvelopeUnion:
    """A ``PoseEnvelope``, a ``volume.FlightVolume`` or an ``EnvelopeUnion`` of them from the dict a checkpoint
    or a cache stores."""
    d = dict(d)
    kind = d.pop("kind", "")
    if kind == "union":
        return EnvelopeUnion(tuple(envelope_from_dict(p) for p in d["parts"]), tuple(float(w) for w in d["weights"]))
    if kind == "volume":
        return FlightVolume(**{k: tuple(v) if isinstance(v, (list, tuple)) else v for k, v in d.items()})
    return PoseEnvelope.from_dict(d)


TRAIN_ENVELOPE = PoseEnvelope()
"""The outback leg (x = 0 .. -7.5 m at 1 m, facing the bow) and well beyond, 0.1 .. 2.5 m high."""

FLIGHT_ENVELOPE = EnvelopeUnion((TRAIN_ENVELOPE, FLIGHT_VOLUME), (0.35, 0.65))
"""The flight volume and the corridor over the deck: the volume starts 2 m from the landing spot, and a
flight takes off from the deck and lands on it, so a checkpoint for whole flights sees both."""

MISSION_ENVELOPE = PoseEnvelope(
    x_m=(-7.5, 0.0), y_m=(-0.3, 0.3), z_m=(0.1, 1.2), yaw_deg=(-5.0, 5.0), roll_deg=(-5.0, 5.0),
    pitch_deg=(-5.0, 5.0), wild_fraction=0.0,
)
"""Where the outback mission flies: the evaluation's held-out poses are drawn from here."""

EVAL_SEED = 9_000_001
"""Seed of the held-out evaluation frames (training uses small seeds; never this one)."""

CALIBRATION_SEED = EVAL_SEED + 10
"""Seed of the frames the fix covariance is calibrated on (``vitlctl eval perception --calibrate``): never reported."""


def sample_body_pose(env: PoseEnvelope, rng: np.random.Generator) -> Pose:
    """One body pose ``T_SB`` drawn from ``env``."""
    x, y, z = (rng.uniform(*env.x_m), rng.uniform(*env.y_m), rng.uniform(*env.z_m))
    roll, pitch, yaw = rng.uniform(*env.roll_deg), rng.uniform(*env.pitch_deg), rng.uniform(*env.yaw_deg)
    if rng.random() < env.wild_fraction:
        yaw = rng.uniform(-180.0, 180.0)
        pitch = rng.uniform(-40.0, 40.0)
    return Pose.from_xyz_rpy_deg([x, y, z], [roll, pitch, yaw])


def downsample(image: np.ndarray, factor: int) -> np.ndarray:
    """(H, W, 3) uint8 -> (H/f, W/f, 3) uint8 by the mean of each f x f block (what the model does to a frame)."""
    if factor == 1:
        return image
    h, w, c = image.shape
    blocks = image.reshape(h // factor, factor, w // factor, factor, c).astype(np.float32)
    return np.clip(np.rint(blocks.mean(axis=(1, 3))), 0, 255).astype(np.uint8)


@dataclass
class Sample:
    """One rendered frame and its keypoint ground truth."""

    image: np.ndarray  # (H, W, 3) uint8 at the stored resolution
    uv: np.ndarray  # (6, 32, 2) float32 full-resolution pixels (NaN behind the camera)
    visible: np.ndarray  # (6, 32) bool
    depth_m: np.ndarray  # (6, 32) float32 camera z
    T_SC: np.ndarray  # (4, 4) camera pose in S
    exposure_ev: float = float("nan")  # the look's exposure where the data set sets it (a flight volume's)


def render_sample(renderer, env, seed: int, index: int, factor: int = 1) -> Sample:
    """Frame ``index`` of the data set ``seed``: pose and appearance from ``default_rng([seed, index])``.

    ``env`` is a ``PoseEnvelope`` (the look's exposure as the renderer randomises it), a
    ``volume.FlightVolume`` (which draws the exposure too) or an ``EnvelopeUnion`` (a part drawn first)."""
    from dataclasses import replace

    rng = np.random.default_rng([seed, index])
    ev = float("nan")
    if isinstance(env, EnvelopeUnion):
        env = env.pick(rng)
    if isinstance(env, FlightVolume):
        T_SB, ev = env.sample(rng)
        look = replace(renderer.appearance(rng), exposure_ev=ev)
        frame = renderer.render(renderer.camera.pose_in_ship(T_SB), rng, look=look)
    else:
        T_SB = sample_body_pose(env, rng)
        frame = renderer.render_body(T_SB, rng)
    T = np.eye(4)
    T[:3, :3] = frame.T_SC.R
    T[:3, 3] = frame.T_SC.p
    kp = frame.keypoints
    return Sample(downsample(frame.image, factor), kp.uv.astype(np.float32), kp.visible.copy(),
                  kp.depth_m.astype(np.float32), T, ev)


# --------------------------------------------------------------------------- the on-disk cache


RENDERERS = ("mesh", "gaussian")
"""Renderers a data set can come from (options of the ``renderer`` group, each with its default config)."""


@dataclass(frozen=True)
class CacheSpec:
    """What a cached data set holds: ``n`` frames of seed ``seed`` from ``envelope`` at 1/``factor`` resolution,
    rendered by ``renderer`` (one of ``RENDERERS``, with that option's default config)."""

    n: int
    seed: int
    factor: int
    envelope: PoseEnvelope  # or a volume.FlightVolume or an EnvelopeUnion
    width_px: int = 640
    height_px: int = 480
    version: int = 1
    renderer: str = "mesh"

    def __post_init__(self):
        if self.renderer not in RENDERERS:
            raise ValueError(f"CacheSpec.renderer: one of {', '.join(RENDERERS)}, got {self.renderer!r}")

    def key(self) -> str:
        """Folder name: a mesh data set keeps the key it had before specs named their renderer."""
        d = asdict(self)
        d["envelope"] = envelope_to_dict(self.envelope)
        tag = ""
        if self.renderer == "mesh":
            del d["renderer"]
        else:
            tag = f"{self.renderer}-"
        blob = json.dumps(d, sort_keys=True).encode()
        return f"{tag}n{self.n}-s{self.seed}-f{self.factor}-" + hashlib.sha1(blob).hexdigest()[:10]


def make_renderer(name: str):
    """A renderer for data sets: option ``name`` of the ``renderer`` group with its default config."""
    from vitlctl.config import target_of
    from vitlctl.config.renderer import SCHEMAS

    if name not in RENDERERS:
        raise ValueError(f"renderer: one of {', '.join(RENDERERS)}, got {name!r}")
    cfg = SCHEMAS[name]()
    return target_of(cfg)(cfg)


class FrameCache:
    """Memory-mapped arrays of a rendered data set (images, uv, visible, depth, T_SC)."""

    FIELDS = ("images", "uv", "visible", "depth", "T_SC")

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.images = np.load(self.folder / "images.npy", mmap_mode="r")
        self.uv = np.load(self.folder / "uv.npy")
        self.visible = np.load(self.folder / "visible.npy")
        self.depth = np.load(self.folder / "depth.npy")
        self.T_SC = np.load(self.folder / "T_SC.npy")

    def __len__(self) -> int:
        return len(self.uv)


def _fill(folder: str, spec_json: str, start: int, stop: int) -> None:
    """Worker: render frames [start, stop) into the open-memmap files of ``folder``."""
    import numba

    # One render thread per worker (the workers are the parallelism).  Set per call, not through the
    # environment: NUMBA_NUM_THREADS cannot change once numba's threads run in this process.
    prev = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        _fill_frames(folder, spec_json, start, stop)
    finally:
        numba.set_num_threads(prev)


_RENDERERS: dict[str, object] = {}
"""This process's renderer of each kind, kept across chunks (the Gaussian one builds 200k splats first)."""


def _fill_frames(folder, spec_json, start, stop) -> None:
    d = json.loads(spec_json)
    env = envelope_from_dict(d["envelope"])
    name = d.get("renderer", "mesh")
    if name not in _RENDERERS:
        _RENDERERS[name] = make_renderer(name)
    renderer = _RENDERERS[name]
    f = Path(folder)
    arrays = {name: np.load(f / f"{name}.npy", mmap_mode="r+") for name in FrameCache.FIELDS}
    for i in range(start, stop):
        s = render_sample(renderer, env, d["seed"], i, d["factor"])
        arrays["images"][i] = s.image
        arrays["uv"][i] = s.uv
        arrays["visible"][i] = s.visible
        arrays["depth"][i] = s.depth_m
        arrays["T_SC"][i] = s.T_SC
    for a in arrays.values():
        a.flush()


def build_cache(spec: CacheSpec, root: Path = Path("runs/cache/perception"), workers: int = 2,
                progress=None) -> FrameCache:
    """The cache for ``spec`` under ``root``, rendering it first if it is not there (or incomplete).

    Rendering is split into chunks over ``workers`` processes; ``progress(done, total)``
    is called as chunks finish.  A ``done.json`` marks a complete cache.
    """
    import concurrent.futures as cf
    import multiprocessing as mp

    folder = Path(root) / spec.key()
    if (folder / "done.json").exists():
        return FrameCache(folder)
    folder.mkdir(parents=True, exist_ok=True)
    h, w = spec.height_px // spec.factor, spec.width_px // spec.factor
    shapes = {"images": ((spec.n, h, w, 3), np.uint8), "uv": ((spec.n, N_COMPONENTS, N_KEYPOINTS, 2), np.float32),
              "visible": ((spec.n, N_COMPONENTS, N_KEYPOINTS), np.bool_),
              "depth": ((spec.n, N_COMPONENTS, N_KEYPOINTS), np.float32), "T_SC": ((spec.n, 4, 4), np.float64)}
    for name, (shape, dtype) in shapes.items():
        np.lib.format.open_memmap(folder / f"{name}.npy", mode="w+", dtype=dtype, shape=shape).flush()
    chunk = min(250, max(1, -(-spec.n // (4 * max(workers, 1)))))  # small sets still spread over the workers
    bounds = [(a, min(a + chunk, spec.n)) for a in range(0, spec.n, chunk)]
    spec_json = json.dumps(asdict(spec))
    done = 0
    if workers <= 1:
        for a, b in bounds:
            _fill(str(folder), spec_json, a, b)
            done += b - a
            if progress:
                progress(done, spec.n)
    else:
        with cf.ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(_fill, str(folder), spec_json, a, b): b - a for a, b in bounds}
            for fut in cf.as_completed(futures):
                fut.result()
                done += futures[fut]
                if progress:
                    progress(done, spec.n)
    (folder / "done.json").write_text(json.dumps(asdict(spec), indent=2))
    return FrameCache(folder)
