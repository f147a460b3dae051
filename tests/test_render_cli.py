"""vitlctl render export-ply / frame and the render benchmark (render_app is mounted here as the lead will)."""

import json

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from vitlctl.render.bench import bench_render
from vitlctl.render.cli import bench_render_command, render_app
from vitlctl.render.ply import read_ply


@pytest.fixture(scope="module")
def app():
    root = typer.Typer()
    root.add_typer(render_app, name="render")
    bench = typer.Typer()
    root.add_typer(bench, name="bench")
    bench.command("render")(bench_render_command)
    return root


def run(app, *args):
    return CliRunner().invoke(app, list(args))


def test_export_ply_writes_a_loadable_3dgs_file(app, tmp_path):
    out = tmp_path / "ship.ply"
    r = run(app, "render", "export-ply", str(out), "--gaussians", "3000")
    assert r.exit_code == 0, r.output
    m = read_ply(out)
    assert len(m) == 3000 and m.sh_degree == 3
    assert m.means[:, 0].min() > -9.1 and m.means[:, 0].max() < 21.1  # stern to stem
    assert np.allclose(m.sh[:, 1:], 0.0)


def test_frame_writes_png_and_keypoints(app, tmp_path):
    import cv2

    out = tmp_path / "f.png"
    r = run(app, "render", "frame", "--xyz", "-4", "0", "1", "--out", str(out), "--keypoints")
    assert r.exit_code == 0, r.output
    img = cv2.imread(str(out))
    assert img.shape == (480, 640, 3)
    rec = json.loads(out.with_suffix(".json").read_text())
    assert rec["visible_keypoints"]["superstructure"] >= 12
    assert len(rec["keypoints_uv"]["bridge"]) == 32


def test_frame_mission_strip(app, tmp_path):
    out = tmp_path / "strip"
    r = run(app, "render", "frame", "--mission", "outback", "--frames", "3", "--out", str(out), "camera.fx_px=400")
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in out.iterdir()) == ["frame_000.png", "frame_001.png", "frame_002.png", "frames.json",
                                                    "strip.png"]
    frames = json.loads((out / "frames.json").read_text())["frames"]
    xs = [f["body_xyz_m"][0] for f in frames]
    assert min(xs) < -3.0 and max(xs) <= 0.0  # along the aft leg
    assert all(f["visible_keypoints"]["superstructure"] > 0 for f in frames)


@pytest.mark.parametrize("args,needle", [
    (["render", "frame", "camera.fx_px=-1"], "camera.fx_px: must be > 0, got -1.0"),
    (["render", "frame", "--renderer", "nope"], "renderer: no option 'nope'; options: gaussian, mesh"),
    (["render", "frame", "--mission", "nope"], "mission"),
    (["render", "frame", "--renderer", "gaussian", "ply_path=/nonexistent/x.ply"], "/nonexistent/x.ply: no such file"),
])
def test_bad_input_is_one_line_and_exit_2(app, args, needle):
    r = run(app, *args)
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], r.output


def test_bench_render_rows():
    result = bench_render(gaussians=(2000,), mesh_frames=3, gaussian_frames=2, warmup=1)
    rows = result["rows"]
    assert [(r["renderer"], r["gaussians"]) for r in rows] == [("mesh", None), ("gaussian", 2000), ("gaussian", 2000)]
    assert rows[0]["fps"] > 0 and rows[1]["fps"] > 0 and rows[1]["backend"].startswith("cpu")
    assert rows[2]["backend"].startswith("gsplat")
    if rows[2]["fps"] is None:
        assert rows[2]["note"].startswith("not measured: ")
    assert result["resolution"] == [640, 480]


def test_bench_render_command_writes_json(app, tmp_path):
    out = tmp_path / "bench.json"
    r = run(app, "bench", "render", "--json", str(out), "--gaussians", "2000", "--frames", "1")
    assert r.exit_code == 0, r.output
    rows = json.loads(out.read_text())["rows"]
    assert {"renderer", "gaussians", "fps"} <= set(rows[0]) and len(rows) == 3
    # not a terminal: a plain line as each row starts (and every 10 s), no live bar
    progress = [x for x in r.output.splitlines() if x.startswith("bench render ")]
    assert progress[:2] == ["bench render 0/16: row 1: mesh", "bench render 15/16: row 2: gaussian cpu 2,000"], r.output
