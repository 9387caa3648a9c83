"""`survey`: survey the crosses of a building; `survey demo` runs the main job on a simulation."""

from __future__ import annotations

from pathlib import Path

import click
from tqdm import tqdm

from cli.common import force_option, user_errors


@click.group(help="Survey a building's identical ceiling crosses (x, y, theta) by bundle "
                  "adjustment over a robot drive, and check the result.")
@click.version_option(package_name="ceilnav")
def main():
    pass


@main.command(help="Run the main job on a built-in simulated building and print its accuracy "
                   "against the simulator's truth.")
@click.option("--out", type=click.Path(path_type=Path), default=Path("demo-out"),
              show_default=True, help="Folder for the files the demo writes.")
@click.option("--seed", type=int, default=0, show_default=True)
@force_option
@user_errors
def demo(out, seed, force):
    from survey.demo import run_demo

    if out.exists() and any(out.iterdir()) and not force:
        click.echo(f"{out} exists: rerunning with --force overwrites it", err=True)
        force = True  # the demo's own folder: rerunning it is the point
    with tqdm(desc="localize", unit="frame", disable=None) as bar:
        res = run_demo(out, seed=seed, force=force, progress=bar.update)
    click.echo(res.table())
    click.echo(f"files: {out}/ (map.yaml, calib.yaml, drive/, detections.csv, poses.csv)")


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


if __name__ == "__main__":
    main()
