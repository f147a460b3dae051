"""Command line of the renderers: ``vitlctl render export-ply|frame`` and ``vitlctl bench render``.

Registered by ``vitlctl/cli/__init__.py``::

    from vitlctl.render.cli import bench_render_command, render_app
    app.add_typer(render_app, name="render")
    bench_app.command("render")(bench_render_command)

Extra arguments of ``frame`` are renderer and camera overrides (``supersample=2``
or ``renderer.supersample=2``; ``camera.pitch_down_deg=12``).  Bad input stops with one line and
exit code 2.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console

from vitlctl.console import PASS_THROUGH as _PASS_THROUGH
from vitlctl.console import fail as _fail

render_app = typer.Typer(no_args_is_help=True, add_completion=False,
                         help="Render camera frames of the ship; export the ship as a 3DGS .ply.")

console = Console()


@render_app.command("export-ply")
def export_ply(
    out: Path = typer.Argument(..., help="The .ply file to write."),
    gaussians: int = typer.Option(200_000, "--gaussians", "-n", help="Number of Gaussians."),
    sh_degree: int = typer.Option(3, help="SH degree of the file layout (0-3; higher bands are zero)."),
    seed: int = typer.Option(0, help="Seed of the surplus-sample removal."),
):
    """Write the procedural ship as a standard (INRIA-layout) 3DGS .ply."""
    from vitlctl.config.renderer import GaussianRendererConfig
    from vitlctl.render.export import ship_gaussians
    from vitlctl.render.ply import write_ply
    from vitlctl.scene import randomize

    if gaussians <= 0:
        _fail(f"--gaussians: must be > 0, got {gaussians}")
    if not 0 <= sh_degree <= 3:
        _fail(f"--sh-degree: must be 0..3, got {sh_degree}")
    with console.status(f"sampling {gaussians:,} Gaussians on the ship..."):
        model = ship_gaussians(gaussians, randomize.nominal(GaussianRendererConfig().appearance),
                               sh_degree=sh_degree, seed=seed)
    try:
        path = write_ply(out, model)
    except OSError as exc:
        _fail(f"{out}: cannot write ({exc.strerror})")
    console.print(f"wrote {path} ({len(model):,} Gaussians, SH degree {sh_degree}, "
                  f"{path.stat().st_size / 1e6:.1f} MB)")


def _renderer(name: str, overrides: list[str]):
    from vitlctl.config import ConfigError
    from vitlctl.render.load import load_renderer

    try:
        return load_renderer(name, overrides)
    except ConfigError as exc:
        _fail(str(exc))


def _overlay(image, frame):
    """A copy of the frame with visible keypoints as filled dots, occluded ones as rings (per-component colour)."""
    import cv2
    import numpy as np

    palette = [(230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180)]
    out = np.ascontiguousarray(image.copy())
    kp = frame.keypoints
    for c in range(kp.uv.shape[0]):
        for k in range(kp.uv.shape[1]):
            if kp.visible[c, k]:
                cv2.circle(out, tuple(int(round(v)) for v in kp.uv[c, k]), 3, palette[c % 6], -1, cv2.LINE_AA)
            elif kp.occluded[c, k]:
                cv2.circle(out, tuple(int(round(v)) for v in kp.uv[c, k]), 3, palette[c % 6], 1, cv2.LINE_AA)
    return out


def _frame_record(frame, t=None, xyz=None, yaw_deg=None) -> dict:
    kp = frame.keypoints
    rec = {}
    if t is not None:
        rec["t_s"] = round(float(t), 3)
    if xyz is not None:
        rec["body_xyz_m"] = [round(float(v), 4) for v in xyz]
        rec["yaw_deg"] = float(yaw_deg)
    rec["T_SC"] = {"R": frame.T_SC.R.round(6).tolist(), "p": frame.T_SC.p.round(6).tolist()}
    rec["visible_keypoints"] = {n: int(v) for n, v in zip(kp.names, kp.visible.sum(axis=1))}
    rec["keypoints_uv"] = {n: kp.uv[i].round(2).tolist() for i, n in enumerate(kp.names)}
    rec["keypoints_visible"] = {n: kp.visible[i].tolist() for i, n in enumerate(kp.names)}
    return rec


def _save_png(path: Path, rgb) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), rgb[:, :, ::-1]):
        _fail(f"{path}: cannot write PNG")


@render_app.command(context_settings=_PASS_THROUGH)
def frame(
    ctx: typer.Context,
    renderer: str = typer.Option("mesh", "--renderer", "-r", help="Renderer option: mesh or gaussian."),
    xyz: tuple[float, float, float] = typer.Option((0.0, 0.0, 1.0), help="Body CoM position in the ship frame [m]."),
    yaw_deg: float = typer.Option(0.0, help="Heading in the ship frame (0 = facing the bow) [deg]."),
    roll_deg: float = typer.Option(0.0, help="Body roll [deg]."),
    pitch_deg: float = typer.Option(0.0, help="Body pitch [deg] (positive: nose down)."),
    mission: str = typer.Option(None, help="Render a strip of frames along this mission (conf/mission/NAME.yaml)."),
    frames: int = typer.Option(8, help="Frames in the --mission strip."),
    out: Path = typer.Option(None, help="PNG to write (one frame) or folder (--mission); default under runs/render/."),
    seed: int = typer.Option(None, help="Randomise the look with this seed (default: the nominal look)."),
    keypoints: bool = typer.Option(False, "--keypoints", help="Draw keypoints (filled: visible, ring: occluded)."),
):
    """Write the PNG a camera at a body pose sees (``--mission NAME``: a strip of frames along the mission)."""
    import numpy as np

    from vitlctl.scene.camera import body_pose

    overrides = [a for a in ctx.args if not a.startswith("-")]
    unknown = [a for a in ctx.args if a.startswith("-")]
    if unknown:
        _fail(f"unknown option {unknown[0]}")
    r = _renderer(renderer, overrides)
    rng = np.random.default_rng(seed) if seed is not None else None
    if mission is None:
        path = out or Path("runs/render/frame.png")
        f = r.render_body(body_pose(xyz, np.deg2rad(yaw_deg), np.deg2rad(roll_deg), np.deg2rad(pitch_deg)), rng)
        _save_png(path, _overlay(f.image, f) if keypoints else f.image)
        rec = _frame_record(f, xyz=xyz, yaw_deg=yaw_deg)
        path.with_suffix(".json").write_text(json.dumps(rec, indent=1))
        vis = ", ".join(f"{n} {v}" for n, v in rec["visible_keypoints"].items())
        console.print(f"wrote {path} (visible keypoints: {vis})")
        return
    _mission_strip(r, renderer, mission, frames, out, rng, keypoints)


def _mission_strip(r, renderer: str, mission: str, frames: int, out: Path | None, rng, keypoints: bool) -> None:
    import cv2
    import numpy as np

    from vitlctl.config import ConfigError, load
    from vitlctl.nodes.mission import plan
    from vitlctl.scene.camera import body_pose

    if frames < 1:
        _fail(f"--frames: must be >= 1, got {frames}")
    try:
        _, typed = load([f"+mission={mission}"])
    except ConfigError as exc:
        _fail(str(exc))
    traj = plan(typed.mission, typed.vehicle.gear_height_m)
    flying = [s for s in traj.segments if s.phase not in ("idle",)]
    t0, t1 = flying[0].t0, flying[-1].t1
    ts = np.linspace(t0, t1, frames + 2)[1:-1]  # skip the instants on the deck
    pos = traj.sample(ts).pos
    folder = out or Path("runs/render") / f"{mission}-{renderer}"
    records, thumbs = [], []
    for k, (t, p) in enumerate(zip(ts, pos)):
        f = r.render_body(body_pose(p, traj.yaw_rad), rng)
        img = _overlay(f.image, f) if keypoints else f.image
        _save_png(folder / f"frame_{k:03d}.png", img)
        records.append({"file": f"frame_{k:03d}.png", **_frame_record(f, t, p, np.rad2deg(traj.yaw_rad))})
        thumbs.append(cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA))
    cols = min(4, len(thumbs))
    while len(thumbs) % cols:
        thumbs.append(np.zeros_like(thumbs[0]))
    strip = np.vstack([np.hstack(thumbs[i : i + cols]) for i in range(0, len(thumbs), cols)])
    _save_png(folder / "strip.png", strip)
    (folder / "frames.json").write_text(json.dumps({"mission": mission, "renderer": renderer, "frames": records},
                                                   indent=1))
    console.print(f"wrote {len(records)} frames, strip.png and frames.json to {folder}")


def bench_render_command(
    json_path: Path = typer.Option(None, "--json", help="Write the figures to this JSON file."),
    gaussians: str = typer.Option("100000,1000000", help="Comma-separated Gaussian counts for the 3DGS rows."),
    frames: int = typer.Option(20, help="Timed frames per 3DGS row (the mesh row times 15x as many)."),
):
    """Frames per second at 640x480 of the mesh and 3DGS renderers (CPU; gsplat where CUDA is present)."""
    from rich.table import Table

    from vitlctl.console import ProgressLog

    from vitlctl.render.bench import bench_render

    try:
        counts = tuple(int(c) for c in gaussians.split(",") if c.strip())
    except ValueError:
        _fail(f"--gaussians: expected comma-separated integers, got {gaussians!r}")
    if not counts or min(counts) <= 0 or frames < 1:
        _fail("--gaussians needs counts > 0 and --frames >= 1")
    # frames rendered over all rows (a CUDA row adds its own); a log: a line every LOG_EVERY_S and one per row
    with ProgressLog("bench render", 15 * frames + len(counts) * frames, console) as prog:
        frames_done, planned, rows_seen = [0], [0], [0]

        def progress(desc: str, total: int):
            planned[0] += total
            rows_seen[0] += 1
            prog.note(frames_done[0], f"row {rows_seen[0]}: {desc}")

            def advance() -> None:
                frames_done[0] += 1
                prog.update(frames_done[0], desc, total=max(planned[0], prog.total))

            return advance

        result = bench_render(gaussians=counts, mesh_frames=15 * frames, gaussian_frames=frames, progress=progress)
    table = Table(title=f"bench render ({result['resolution'][0]}x{result['resolution'][1]}, "
                        f"{result['machine']['numba_threads']} threads)")
    for col in ("renderer", "backend", "gaussians", "FPS", "ms/frame (median)"):
        table.add_column(col, justify="right")
    for row in result["rows"]:
        fps = "-" if row["fps"] is None else f"{row['fps']:.1f}"
        ms = row.get("note", "") if row["fps"] is None else f"{row['ms_per_frame_median']:.1f}"
        g = "-" if row["gaussians"] is None else f"{row['gaussians']:,}"
        table.add_row(row["renderer"], row["backend"], g, fps, ms)
    console.print(table)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(result, indent=2))
        console.print(f"wrote {json_path}")
