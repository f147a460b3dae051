"""The shipped TNN-MO checkpoint through the estimator: accuracy on fixed held-out frames, bad frames,
ONNX export, and the ``perception=tnnmo`` flight node."""

import json

import numpy as np
import pytest

from vitlctl.config.scheduling import GridSchedulingConfig
from vitlctl.frames import Pose
from vitlctl.messages import State
from vitlctl.config.perception import TnnmoPerceptionConfig
from vitlctl.perception.data import EVAL_SEED, MISSION_ENVELOPE, render_sample
from vitlctl.perception.estimator import DEFAULT_CHECKPOINT, TnnmoEstimator
from vitlctl.perception.eval import evaluate, pose_errors
from vitlctl.config.renderer import MeshRendererConfig
from vitlctl.render.mesh import MeshRenderer
from vitlctl.scene.camera import Camera

# The shipped checkpoint on 30 held-out mission frames (seed EVAL_SEED + 1): what it must keep meeting.
# Measured when it was shipped: detection 1.0, 0.389 % of range, 0.254 deg (medians); the bounds are
# the "aim for half" of its 1 % / 2 deg / 90 % targets.
MIN_DETECTION = 0.95
MAX_POSITION_PCT_RANGE = 0.5
MAX_ROTATION_DEG = 1.0


@pytest.fixture(scope="module")
def estimator():
    return TnnmoEstimator(threads=2)


@pytest.fixture(scope="module")
def renderer():
    return MeshRenderer(MeshRendererConfig())


def test_the_checkpoint_is_shipped_and_small():
    assert DEFAULT_CHECKPOINT.exists()
    assert DEFAULT_CHECKPOINT.stat().st_size < 20e6


def test_shipped_checkpoint_meets_its_accuracy_on_a_fixed_seed_set(estimator, renderer):
    res = evaluate(estimator, n=30, seed=EVAL_SEED + 1, renderer=renderer)
    assert res["detection_rate"] >= MIN_DETECTION, res
    assert res["position_error_pct_range_median"] <= MAX_POSITION_PCT_RANGE, res
    assert res["rotation_error_deg_median"] <= MAX_ROTATION_DEG, res


def test_a_fix_is_a_pose_measurement_with_a_usable_covariance(estimator, renderer):
    s = render_sample(renderer, MISSION_ENVELOPE, EVAL_SEED + 2, 0)
    fix = estimator.estimate(s.image, 12.5, instance=1)
    assert fix is not None and fix.t == 12.5 and fix.instance == 1 and fix.source == "tnnmo"
    assert np.allclose(fix.R.T @ fix.R, np.eye(3), atol=1e-9) and np.linalg.det(fix.R) == pytest.approx(1.0)
    assert fix.cov.shape == (6, 6) and np.allclose(fix.cov, fix.cov.T)
    assert np.all(np.linalg.eigvalsh(fix.cov) > 0)
    T = Pose(s.T_SC[:3, :3], s.T_SC[:3, 3])
    e_m, _, e_deg = pose_errors(T, fix.R, fix.p)
    assert e_m < 0.5 and e_deg < 5.0


def _bad_frames(good):
    trunc_rows = good[:300]
    zero_tail = good.copy()
    zero_tail[-40:] = 0
    nan_frame = good.astype(np.float32)
    nan_frame[10, 10, 0] = np.nan
    return [
        ("blank", np.zeros_like(good)),
        ("blank", np.full_like(good, 128)),
        ("truncated", trunc_rows),
        ("truncated", zero_tail),
        ("truncated", good.reshape(-1)[: good.size // 2]),
        ("wrong_size", good[:, :600]),
        ("wrong_size", np.zeros((240, 320, 3), np.uint8) + 50),
        ("wrong_dtype", good.astype(np.float32)),
        ("wrong_dtype", good.astype(np.uint16)),
        ("nonfinite", nan_frame),
        ("wrong_shape", good[:, :, 0]),
        ("wrong_shape", np.zeros((480, 640, 4), np.uint8)),
        ("wrong_type", good.tolist()[:2]),
        ("wrong_type", None),
    ]


def test_bad_frames_give_a_counted_no_fix(renderer):
    est = TnnmoEstimator(threads=2)
    good = render_sample(renderer, MISSION_ENVELOPE, EVAL_SEED + 3, 0).image
    cases = _bad_frames(good)
    for reason, frame in cases:
        assert est.estimate(frame, 1.0) is None, reason
    expected = {}
    for reason, _ in cases:
        expected[reason] = expected.get(reason, 0) + 1
    got = {k: v for k, v in est.summary()["no_fix"].items() if v}
    assert got == expected
    assert est.fixes == 0


def test_a_frame_without_the_ship_gives_no_fix(renderer):
    """Looking straight up into the sky: no component present, counted as such."""
    est = TnnmoEstimator(threads=2)
    T_SC = Pose.from_xyz_rpy_deg([-3.0, 0.0, 1.0], [0.0, 0.0, 0.0])  # camera z (optical axis) = ship z: up
    frame = renderer.render(T_SC, np.random.default_rng(0))
    assert not frame.keypoints.visible.any()
    assert est.estimate(frame.image, 0.0) is None
    assert est.summary()["no_fix"]["no_confident_component"] + est.summary()["no_fix"]["pnp_failed"] == 1


def test_onnx_export_matches_torch(estimator, tmp_path):
    pytest.importorskip("onnxruntime")
    from vitlctl.perception.onnx_export import export_and_check

    res = export_and_check(estimator.model, tmp_path / "tnnmo.onnx", n_frames=1)
    d = res["max_abs_diff"]
    assert d["kp_px"] < 0.01, d  # keypoints agree to a hundredth of a pixel
    assert d["presence_logit"] < 1e-3 and d["vis_logit"] < 1e-3 and d["log_sigma"] < 1e-3, d


def test_the_onnxruntime_backend_gives_the_torch_fixes_and_is_exported_once(estimator, renderer, tmp_path, monkeypatch):
    """``perception.backend=onnxruntime``: the same fixes as torch on rendered frames (the graph is the same), from an
    export cached by the checkpoint's content; an unknown backend is one line."""
    pytest.importorskip("onnxruntime")
    from vitlctl.perception.estimator import BackendError

    monkeypatch.setenv("VITLCTL_CACHE", str(tmp_path))
    ort = TnnmoEstimator(threads=2, backend="onnxruntime")
    cached = list((tmp_path / "onnx").glob("*.onnx"))
    assert len(cached) == 1
    mtime = cached[0].stat().st_mtime_ns
    TnnmoEstimator(threads=2, backend="onnxruntime")  # a second start reuses the export
    assert [p.stat().st_mtime_ns for p in (tmp_path / "onnx").glob("*.onnx")] == [mtime]
    fixes = 0
    for i in range(4):
        img = render_sample(renderer, MISSION_ENVELOPE, EVAL_SEED + 10 + i, 0).image
        a, b = estimator.network(img), ort.network(img)
        assert np.max(np.abs(a["uv"] - b["uv"])) < 0.01 and np.max(np.abs(a["presence"] - b["presence"])) < 1e-4
        fa, fb = estimator.estimate(img, 1.0), ort.estimate(img, 1.0)
        assert (fa is None) == (fb is None)
        if fa is not None:
            fixes += 1
            assert np.max(np.abs(fa.p - fb.p)) < 1e-3 and np.max(np.abs(fa.R - fb.R)) < 1e-4
            assert np.allclose(fa.cov, fb.cov, rtol=0.02, atol=1e-9)
    assert fixes >= 3
    with pytest.raises(BackendError, match=r"^perception.backend: 'tensorrt'; one of torch, onnxruntime$"):
        TnnmoEstimator(backend="tensorrt")


class _Bus:
    def __init__(self):
        self.sent = []

    def publish(self, topic, msg, delay_s=0.0):
        self.sent.append((topic, msg, delay_s))


def test_tnnmo_perception_node_publishes_late_fixes_of_the_rendered_frames():
    from vitlctl.perception.node import TnnmoPerception

    cfg = TnnmoPerceptionConfig()
    camera = Camera.default()
    node = TnnmoPerception(cfg, scheduling=GridSchedulingConfig(rate_hz=5.0, instances=2), camera=camera,
                           rng=np.random.default_rng(0), period_s=0.005)
    bus = _Bus()
    R = Pose.from_xyz_rpy_deg([0, 0, 0], [0.0, 0.0, 1.0]).R
    for i in range(9):  # 0.0 .. 0.8 s on the grid
        t = 0.1 * i
        x = np.array([-0.5 * t - 1.0, 0.0, 1.0])
        node.on_message("truth", State(t, x, np.zeros(3), R, np.zeros(3), np.zeros(4), np.zeros(3), False), t)
        node.tick(t, bus)
    fixes = [(m, d) for topic, m, d in bus.sent if topic == "fix"]
    assert len(fixes) + node.no_fix == 5  # frames at 0, 0.2, 0.4, 0.6, 0.8 s; none dropped at 5 Hz
    assert len(fixes) >= 4
    for m, delay in fixes:
        assert 0.5 < delay < 0.62  # 0.19 s link (+- jitter) + 0.36 s inference
        x_true = np.array([-0.5 * m.t - 1.0, 0.0, 1.0])
        p_true = x_true + R @ camera.T_BC.p
        assert np.linalg.norm(m.p - p_true) < 0.3
    s = node.summary()
    assert s.fixes == len(fixes) and set(s.no_fix) >= {"blank", "pnp_failed"}


def test_beyond_its_training_envelope_it_says_no_fix_rather_than_a_wrong_one(estimator, renderer):
    """The outback leg flown 15 m out (past the envelope's x = -9 m): the frames there used to give fixes 2-11 m
    and 5-45 deg off with confident covariances.  Now every frame gives no fix or a correct one, never a gross error."""
    rng = np.random.default_rng(15)
    reasons = []
    for x in np.arange(-9.5, -15.01, -0.5):
        T_SB = Pose.from_xyz_rpy_deg([x, 0.0, 1.0], [0.0, 0.0, 0.0])
        frame = renderer.render_body(T_SB, rng)
        d = estimator.estimate_detailed(frame.image, 0.0)
        reasons.append(d.reason)
        if d.fix is not None:
            e_m, pct, deg = pose_errors(frame.T_SC, d.fix.R, d.fix.p)
            assert e_m < 0.5 and deg < 3.0, (x, e_m, deg)
    assert sum(r != "" for r in reasons) >= 10, reasons  # it knows it does not know
    assert set(reasons) <= {"", "components_disagree", "outside_envelope", "pnp_failed", "no_confident_component"}


def test_the_flight_checkpoint_fixes_the_15_m_leg_the_corridor_one_refuses(estimator, renderer):
    """checkpoints/tnnmo_flight_cpu.pt, trained over the flight volume and the deck (data.FLIGHT_ENVELOPE):
    on the same 15 m leg as above it gives fixes where the corridor checkpoint says outside_envelope."""
    from vitlctl.perception.data import FLIGHT_ENVELOPE

    flight = TnnmoEstimator(DEFAULT_CHECKPOINT.parent / "tnnmo_flight_cpu.pt", threads=2)
    assert flight.envelope == FLIGHT_ENVELOPE
    rng = np.random.default_rng(15)
    fixes = refused_by_corridor = 0
    for x in np.arange(-9.5, -15.01, -0.5):  # 1.5 m up, as the leg15 mission flies
        frame = renderer.render_body(Pose.from_xyz_rpy_deg([x, 0.0, 1.5], [0.0, 0.0, 0.0]), rng)
        refused_by_corridor += estimator.estimate_detailed(frame.image, 0.0).reason != ""
        d = flight.estimate_detailed(frame.image, 0.0)
        if d.fix is not None:
            fixes += 1
            e_m, pct, deg = pose_errors(frame.T_SC, d.fix.R, d.fix.p)
            assert pct <= 5.0 and deg <= 10.0, (x, e_m, pct, deg)  # measured: at most 2.6 % and 1.5 deg
    assert refused_by_corridor >= 10 and fixes >= 10, (refused_by_corridor, fixes)  # measured: 12 and 12 of 12


def test_the_evaluation_counts_correct_fixes_and_gross_errors_apart(estimator, renderer):
    res = evaluate(estimator, n=12, seed=EVAL_SEED + 1, renderer=renderer)
    assert res["detection_rate"] + res["gross_error_rate"] == pytest.approx(res["fix_rate"])
    assert res["gross_errors"] == 0 and res["outside_envelope"] == 0
    assert 2.0 < res["landing_range_m_median"] < res["range_m_median"]  # the landing spot is nearer than the reference
    assert res["position_error_pct_landing_range_median"] > res["position_error_pct_range_median"]
    assert res["position_error_m_median"] < 0.1


def test_bench_network_times_the_forward_pass_and_refuses_a_bad_backend(cli, tmp_path):
    out = tmp_path / "net.json"
    r = cli("bench", "network", "--backends", "torch", "--frames", "3", "--json", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    (row,) = json.loads(out.read_text())["rows"]
    assert (row["backend"], row["threads"], row["frames"]) == ("torch", 1, 3)
    assert 0 < row["median_ms"] <= row["p90_ms"] <= row["max_ms"] < 5000
    assert "bench network" in r.stdout and "torch" in r.stdout
    r = cli("bench", "network", "--backends", "torch,tensorrt")
    assert r.returncode == 2 and r.stderr.strip() == "error: --backends: tensorrt; each one of torch, onnxruntime"
