"""`survey`: survey the crosses of a building; `survey demo` runs the main job on a simulation."""

from __future__ import annotations

from pathlib import Path

import click
from tqdm import tqdm

from cli.common import force_option, user_errors
from cli.survey_solve_cmd import solve


@click.group(help="Survey a building's identical ceiling crosses (x, y, theta) by bundle "
                  "adjustment over a robot drive, and check the result.")
@click.version_option(package_name="ceilnav")
def main():
    pass


@main.command(help="The commissioning workflow on a built-in simulated building: calib ceiling "
                   "on a bay, survey solve of the building with that calibration, localize of a "
                   "fresh drive with a kidnapping; prints the accuracy against the truth.")
@click.option("--out", type=click.Path(path_type=Path), default=Path("demo-out"),
              show_default=True, help="Folder for the files the demo writes.")
@click.option("--seed", type=int, default=0, show_default=True)
@force_option
@user_errors
def demo(out, seed, force):
    from cli.demo import run_demo

    if out.exists() and any(out.iterdir()) and not force:
        click.echo(f"{out} exists: the demo rewrites its own folder", err=True)
        force = True
    res = run_demo(out, seed=seed, force=force)
    click.echo(res.table())
    click.echo(f"files: {out}/ (calib.yaml, map.yaml, poses.csv, survey-drive/, run-drive/)")


@main.command(help="Write a simulated drive folder (rendered images, odometry) and its truth, "
                   "for trying the tools before a robot is ready. SCENARIO: bay, building, "
                   "multi-height, relocalization or board.")
@click.argument("scenario")
@click.argument("outdir", type=click.Path(path_type=Path))
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--fps", type=float, default=5.0, show_default=True, help="Frames per second.")
@click.option("--mirrored", is_flag=True, help="A flipped image (the driver's flip option).")
@click.option("--jobs", type=int, default=None, help="Rendering processes (default: 2).")
@force_option
@user_errors
def simulate(scenario, outdir, seed, fps, mirrored, jobs, force):
    from ceilnav.sim.scenarios import build_scenario, write_scenario

    scn = build_scenario(scenario, seed=seed, fps=fps, mirrored=mirrored)
    total = len(scn.t) if scenario != "board" else 24
    with tqdm(total=total, desc=f"render {scenario}", unit="frame", disable=None) as bar:
        write_scenario(scn, outdir, force=force, jobs=jobs, progress=bar.update, seed=seed)
    click.echo(f"{scenario}: {total} frames -> {outdir}/ (truth in {outdir}/truth/)")


main.add_command(solve)


@main.command(help="Detect the crosses in every frame of a drive (in parallel, with progress) "
                   "and write detections.csv (t, u, v, theta, sigma_px, score).")
@click.option("--drive", "drive_dir", type=click.Path(path_type=Path), required=True)
@click.option("--calib", "calib_path", type=click.Path(path_type=Path),
              help="calib.yaml: with it, centres are fitted in the undistorted ceiling plane.")
@click.option("--config", "config_path", type=click.Path(path_type=Path),
              help="Detector settings (sample_configs/detector.yaml).")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True)
@click.option("--debug-dir", type=click.Path(path_type=Path),
              help="Write every frame with its detections drawn here.")
@click.option("--jobs", type=int, default=None, help="Processes (default: the cores, up to 2).")
@force_option
@user_errors
def detect(drive_dir, calib_path, config_path, output, debug_dir, jobs, force):
    from ceilnav.formats import read_calib, read_drive, write_detections
    from ceilnav.formats.atomic import check_writable
    from cli.common import detect_with_progress

    check_writable(output, force)
    drive = read_drive(drive_dir)
    calib = read_calib(calib_path) if calib_path else None
    det = detect_with_progress(drive, calib, config_path, jobs, debug_dir)
    write_detections(output, det, force=force)
    per = len(det) / max(len(drive), 1)
    click.echo(f"{len(drive)} frames: {len(det)} crosses ({per:.1f} per frame) -> {output}"
               + (f"; drawn frames in {debug_dir}/" if debug_dir else ""))


if __name__ == "__main__":
    main()
