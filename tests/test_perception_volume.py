"""The flight volume the pose estimator covers: sampling and coordinates (known answers, invariants), data sets
drawn over it, the evaluation's bins and figures, and the command that reports them."""

import json
import math

import numpy as np
import pytest

from vitlctl.frames import Pose
from vitlctl.perception.data import TRAIN_ENVELOPE, CacheSpec, PoseEnvelope, build_cache, envelope_from_dict
from vitlctl.perception.eval import GATE_NEES_6DOF, binned, outside_volume, volume_figures
from vitlctl.perception.volume import FLIGHT_VOLUME, FlightVolume, in_frame_fraction


def test_a_pose_straight_astern_has_the_coordinates_it_was_built_from():
    # 10 m astern and 10 m up: 14.14 m, 45 deg up, azimuth 0, facing the spot (yaw 0 is +x, toward the bow)
    c = FlightVolume.coordinates(Pose.from_xyz_rpy_deg([-10.0, 0.0, 10.0], [0.0, 0.0, 0.0]))
    assert c["range_m"] == pytest.approx(math.sqrt(200)) and c["elevation_deg"] == pytest.approx(45.0)
    assert c["azimuth_deg"] == pytest.approx(0.0) and c["yaw_off_deg"] == pytest.approx(0.0, abs=1e-9)
    # off to port (+y) at 30 deg, facing the spot: yaw -30 deg
    p = 8.0 * np.array([-math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0]) + [0, 0, 1.0]
    c = FlightVolume.coordinates(Pose.from_xyz_rpy_deg(p, [0.0, 0.0, -30.0]))
    assert c["azimuth_deg"] == pytest.approx(30.0) and c["yaw_off_deg"] == pytest.approx(0.0, abs=1e-9)


def test_samples_lie_in_the_volume_and_cover_its_ranges():
    v = FlightVolume(wild_fraction=0.0)
    rng = np.random.default_rng(3)
    draws = [v.sample(rng) for _ in range(2000)]
    coords = [v.coordinates(T) for T, _ev in draws]
    assert all(v.contains(T, 1e-6, 1e-6) for T, _ev in draws)
    for key, (lo, hi) in (("range_m", v.range_m), ("elevation_deg", v.elevation_deg), ("azimuth_deg", v.azimuth_deg)):
        x = np.array([c[key] for c in coords])
        assert lo - 1e-6 <= x.min() < lo + 0.05 * (hi - lo) and hi - 0.05 * (hi - lo) < x.max() <= hi + 1e-6, key
    att = np.array([[c["roll_deg"], c["pitch_deg"], c["yaw_off_deg"]] for c in coords])
    assert np.abs(att).max() <= 15.0 + 1e-6 and np.abs(att).max() > 14.0
    ev = np.array([e for _T, e in draws])
    assert -1.5 <= ev.min() < -1.4 and 0.9 < ev.max() <= 1.0
    # and outside it: too far, too high, turned away
    assert not v.contains(Pose.from_xyz_rpy_deg([-30.0, 0.0, 5.0], [0, 0, 0]))
    assert not v.contains(Pose.from_xyz_rpy_deg([-5.0, 0.0, 8.0], [0, 0, 0]))  # 58 deg up
    assert not v.contains(Pose.from_xyz_rpy_deg([-8.0, 0.0, 2.0], [0, 0, 40.0]))  # 40 deg off the spot


def test_the_share_in_frame_counts_keypoints_on_the_image_in_front_of_the_camera():
    uv = np.array([[[10.0, 10.0], [639.0, 479.0], [-5.0, 10.0], [100.0, 500.0]]])
    depth = np.array([[1.0, 1.0, 1.0, 1.0]])
    assert in_frame_fraction(uv, depth) == pytest.approx(0.5)
    assert in_frame_fraction(uv, -depth) == 0.0  # behind the camera


def test_envelopes_round_trip_through_the_dicts_checkpoints_store():
    from dataclasses import asdict

    assert envelope_from_dict(asdict(FLIGHT_VOLUME)) == FLIGHT_VOLUME
    assert envelope_from_dict(FLIGHT_VOLUME.to_dict()) == FLIGHT_VOLUME
    assert envelope_from_dict(asdict(TRAIN_ENVELOPE)) == TRAIN_ENVELOPE and isinstance(TRAIN_ENVELOPE, PoseEnvelope)
    # the corridor's cache keys are unchanged by the volume's existence; a volume data set has a key of its own
    assert CacheSpec(10, 1, 2, TRAIN_ENVELOPE).key() != CacheSpec(10, 1, 2, FLIGHT_VOLUME).key()


def test_the_flight_envelope_draws_from_both_parts_and_holds_what_either_holds():
    from vitlctl.perception.data import FLIGHT_ENVELOPE, EnvelopeUnion, envelope_to_dict

    d = envelope_to_dict(FLIGHT_ENVELOPE)
    assert envelope_from_dict(json.loads(json.dumps(d))) == FLIGHT_ENVELOPE  # what a checkpoint stores, read back
    assert envelope_to_dict(TRAIN_ENVELOPE) == json.loads(json.dumps(__import__("dataclasses").asdict(TRAIN_ENVELOPE)))
    keys = {CacheSpec(10, 1, 2, e).key() for e in (TRAIN_ENVELOPE, FLIGHT_VOLUME, FLIGHT_ENVELOPE)}
    assert len(keys) == 3
    picks = [FLIGHT_ENVELOPE.pick(np.random.default_rng([1, i])) for i in range(2000)]
    share = sum(p is TRAIN_ENVELOPE for p in picks) / len(picks)
    assert abs(share - 0.35) < 0.035 and all(p in (TRAIN_ENVELOPE, FLIGHT_VOLUME) for p in picks)
    deck = Pose.from_xyz_rpy_deg([-0.5, 0.0, 0.3], [0, 0, 0])  # over the deck: the corridor's, not the volume's
    far = Pose.from_xyz_rpy_deg([-20.0, 0.0, 3.0], [0, 0, 0])  # 20 m astern: the volume's, not the corridor's
    assert TRAIN_ENVELOPE.contains(deck) and not FLIGHT_VOLUME.contains(deck) and FLIGHT_ENVELOPE.contains(deck)
    assert FLIGHT_VOLUME.contains(far) and not TRAIN_ENVELOPE.contains(far) and FLIGHT_ENVELOPE.contains(far)
    assert not FLIGHT_ENVELOPE.contains(Pose.from_xyz_rpy_deg([-40.0, 0.0, 3.0], [0, 0, 0]))
    with pytest.raises(ValueError, match="one non-negative weight per part"):
        EnvelopeUnion((TRAIN_ENVELOPE,), (0.5, 0.5))


def test_a_volume_data_set_draws_its_lighting_and_stores_what_it_drew(tmp_path):
    cache = build_cache(CacheSpec(n=3, seed=5, factor=4, envelope=FLIGHT_VOLUME), root=tmp_path, workers=1)
    from vitlctl.perception.data import make_renderer, render_sample

    s = render_sample(make_renderer("mesh"), FLIGHT_VOLUME, 5, 1, 4)
    np.testing.assert_allclose(cache.T_SC[1], s.T_SC)
    np.testing.assert_array_equal(np.asarray(cache.images[1]), s.image)
    assert -1.5 <= s.exposure_ev <= 1.0
    T_SB, ev = FLIGHT_VOLUME.sample(np.random.default_rng([5, 1]))
    assert s.exposure_ev == ev  # the sample's first draws are the pose and the exposure


def _row(renderer="mesh", fix=True, correct=True, nees=5.0, pct=0.5, rng_m=10.0, in_view=3, **kw):
    r = {"range_m": rng_m, "elevation_deg": 10.0, "azimuth_deg": 0.0, "exposure_ev": 0.0, "in_frame": 0.8,
         "components_in_view": in_view, "renderer": renderer, "fix": fix, "correct": fix and correct,
         "gross_confident": fix and not correct and nees <= GATE_NEES_6DOF}
    if fix:
        r.update(e_m=pct * rng_m / 100, pct_spot=pct, rot=0.3, nees=nees)
    r.update(kw)
    return r


def test_figures_count_correct_fixes_and_confident_gross_errors_apart():
    rows = ([_row() for _ in range(6)] + [_row(correct=False, nees=3.0, pct=40.0)]  # wrong, and the gate takes it
            + [_row(correct=False, nees=900.0, pct=40.0)]  # wrong, but its covariance says so: the gate refuses it
            + [_row(fix=False), _row(fix=False, in_view=1)])
    f = volume_figures(rows)
    assert f["frames"] == 10 and f["fix_rate"] == 0.8 and f["correct_rate"] == 0.6
    assert f["correct_rate_two_in_view"] == pytest.approx(6 / 9) and f["frames_two_in_view"] == 9
    assert f["gross_confident"] == 1 and f["gross_confident_rate"] == 0.1
    assert f["pct_landing_range_median"] == 0.5 and f["nees_median"] == 5.0


def test_bins_split_frames_by_coordinate_and_renderer():
    rows = [_row(rng_m=3.0), _row(rng_m=12.0), _row(rng_m=25.0, renderer="gaussian")]
    b = binned(rows)
    assert [g["frames"] for g in b["range_m"].values()] == [1, 0, 1, 0, 1]  # 25 m is in the last bin
    assert {k: g["frames"] for k, g in b["renderer"].items()} == {"gaussian": 1, "mesh": 2}
    assert sum(g["frames"] for g in b["elevation_deg"].values()) == 3


def test_the_outside_set_is_wider_and_the_command_reports_bins(tmp_path, cli):
    w = outside_volume(FLIGHT_VOLUME)
    assert w.range_m[1] > FLIGHT_VOLUME.range_m[1] and w.attitude_deg > FLIGHT_VOLUME.attitude_deg
    out = cli("eval", "perception", "--volume", "-n", "2", "--outside", "1", "--renderers", "mesh", "--json",
              str(tmp_path / "v.json"))
    assert out.returncode == 0, out.stdout + out.stderr
    res = json.loads((tmp_path / "v.json").read_text())
    assert set(res["bins"]) == {"range_m", "elevation_deg", "azimuth_deg", "exposure_ev", "in_frame", "renderer"}
    assert len(res["rows"]) == 3 and sum(not r["in_volume"] for r in res["rows"]) >= 1
    assert "over the flight volume" in out.stdout
    bad = cli("eval", "perception", "--volume", "--renderers", "raytracer")
    text = bad.stdout + bad.stderr
    assert bad.returncode == 2 and "--renderers: raytracer" in text and "Traceback" not in text
