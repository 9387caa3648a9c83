"""`export`: ceilnav files to and from other tools' formats (ROS camera_info, TUM, CSV, GeoJSON).

Every subcommand reads one file and writes one, atomically, refusing to overwrite without
--force; a bad input is one line on stderr and exit code 2. The formats: docs/interop.md.
"""

from __future__ import annotations

from pathlib import Path

import click

from cli.common import Group, force_option, output_option, user_errors
from cli.config import settings_file

_in = click.Path(path_type=Path)
_out = output_option(required=True)
# the commands with settings: their inputs are checked after --print-config
_out_later = output_option()


CONFIG = "ceilnav.export-config"


class Numbers(click.ParamType):
    """``A,B,...`` on the command line (or a YAML list in a --config file) as a tuple of floats.

    Example: ``Numbers("X,Y,THETA").convert("0.1,0,1.5", None, None) == (0.1, 0.0, 1.5)``.
    """

    def __init__(self, names: str):
        self.names, self.want = names, len(names.split(","))
        self.name = names
        self.expected = f"a list of {self.want} numbers {names}"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            value = list(value)
        parts = value.split(",") if isinstance(value, str) else value
        try:
            if not isinstance(parts, list) or len(parts) != self.want:
                raise ValueError
            out = []
            for p in parts:
                if isinstance(p, bool) or not isinstance(p, (str, int, float)):
                    raise ValueError
                x = float(p)
                if x != x or x in (float("inf"), float("-inf")):
                    raise ValueError
                out.append(x)
            return tuple(out)
        except ValueError:
            self.fail(f"expected {self.names} ({self.want} finite numbers), got {value!r}",
                      param, ctx)


@click.group(name="ceilnav-export", cls=Group,
             help="Convert ceilnav files to and from other tools' formats: ROS camera_info, "
                  "TUM trajectories (evo), CSV and GeoJSON maps, COLMAP models, MCAP files "
                  "for Foxglove.")
@click.version_option(package_name="ceilnav")
def main():
    pass


@main.command("camera-info", help="Write the lens of CALIB (calib.yaml) as a ROS camera_info "
                                  "YAML. Only the lens travels: mount, tilt, mirroring and h_m "
                                  "are recorded in a comment.")
@click.argument("calib_path", type=_in, required=False)
@_out_later
@click.option("--camera-name", default="ceilnav", show_default=True, help="camera_name key.")
@force_option
@user_errors
@settings_file(CONFIG, ["camera_name"], section="camera-info", required=["calib_path", "output"])
def camera_info_cmd(calib_path, output, camera_name, force):
    from ceilnav.formats import read_calib
    from ceilnav.formats.atomic import check_writable
    from ceilnav.interop import write_camera_info

    check_writable(output, force)
    calib = read_calib(calib_path)
    write_camera_info(output, calib, force=force, camera_name=camera_name, source=calib_path)
    click.echo(f"{calib.camera.lensmodel} lens -> {output}")


@main.command("calib-from-camera-info",
              help="Build a calib.yaml from a ROS camera_info YAML plus what it cannot hold: "
                   "the mount on the robot, the ceiling depth and the mirroring.")
@click.argument("camera_info_path", type=_in, required=False)
@click.option("--mount", type=Numbers("X,Y,THETA"), metavar="X,Y,THETA",
              help="Optical centre in the robot frame (m) and direction of image +u (rad).")
@click.option("--mount-z", type=float, default=None,
              help="Height of the optical centre above the floor (m), if known.")
@click.option("--h", "h_m", type=click.FloatRange(min=0, min_open=True),
              help="Optical centre to ceiling distance (m).")
@click.option("--mirrored", is_flag=True, help="The image is a reflection (flipped image).")
@click.option("--tilt", type=Numbers("ROLL,PITCH"), metavar="ROLL,PITCH", default=None,
              help="Camera tilt in radians (default 0,0).")
@_out_later
@force_option
@user_errors
@settings_file(CONFIG, ["mount", "mount_z", "h_m", "mirrored", "tilt"],
               section="calib-from-camera-info", required=["camera_info_path", "mount", "h_m",
                                                           "output"])
def calib_from_camera_info_cmd(camera_info_path, mount, mount_z, h_m, mirrored, tilt, output,
                               force):
    from ceilnav.model.camera import Mount
    from ceilnav.formats import write_calib
    from ceilnav.formats.atomic import check_writable
    from ceilnav.interop import camera_info_to_camera

    check_writable(output, force)
    cam = camera_info_to_camera(camera_info_path, mount=Mount(*mount, z=mount_z), h_m=h_m,
                                mirrored=mirrored, tilt=tilt or (0.0, 0.0))
    write_calib(output, cam, force=force,
                notes=f"from the ROS camera_info {camera_info_path.name}")
    click.echo(f"{cam.lensmodel} lens, h_m {h_m:g} m -> {output}")


@main.command("tum", help="Write POSES (poses.csv) as a TUM trajectory (timestamp tx ty tz qx "
                          "qy qz qw) for evo; lost frames are skipped.")
@click.argument("poses_path", type=_in, required=False)
@_out_later
@click.option("--skip-ambiguous", is_flag=True, help="Also leave out ambiguous frames.")
@force_option
@user_errors
@settings_file(CONFIG, ["skip_ambiguous"], section="tum", required=["poses_path", "output"])
def tum_cmd(poses_path, output, skip_ambiguous, force):
    from ceilnav.formats import read_poses
    from ceilnav.formats.atomic import check_writable
    from ceilnav.interop import write_tum

    check_writable(output, force)
    poses = read_poses(poses_path)
    write_tum(output, poses, force=force, include_ambiguous=not skip_ambiguous)
    keep = {"ok"} if skip_ambiguous else {"ok", "ambiguous"}
    n = sum(s in keep for s in poses.status)
    click.echo(f"{n} of {len(poses)} poses -> {output}")


@main.command("map-csv", help="Write MAP (map.yaml) as a CSV table id,x,y,theta,z,cov_xx,...")
@click.argument("map_path", type=_in)
@_out
@force_option
@user_errors
def map_csv_cmd(map_path, output, force):
    from ceilnav.formats import read_map
    from ceilnav.formats.atomic import check_writable
    from ceilnav.interop import write_map_csv

    check_writable(output, force)
    m = read_map(map_path)
    write_map_csv(output, m, force=force)
    click.echo(f"{len(m)} crosses -> {output}")


@main.command("map-from-csv", help="Write a map.yaml from a CSV table id,x,y,theta[,z,cov_...].")
@click.argument("csv_path", type=_in)
@_out
@force_option
@user_errors
def map_from_csv_cmd(csv_path, output, force):
    from ceilnav.formats import write_map
    from ceilnav.formats.atomic import check_writable
    from ceilnav.interop import read_map_csv

    check_writable(output, force)
    m = read_map_csv(csv_path)
    write_map(output, m, force=force)
    click.echo(f"{len(m)} crosses -> {output}")


@main.command("geojson", help="Write MAP (map.yaml) as a GeoJSON FeatureCollection of Points in "
                              "the building frame (metres, not WGS84).")
@click.argument("map_path", type=_in)
@_out
@force_option
@user_errors
def geojson_cmd(map_path, output, force):
    from ceilnav.formats import read_map
    from ceilnav.formats.atomic import check_writable
    from ceilnav.interop import write_geojson

    check_writable(output, force)
    m = read_map(map_path)
    write_geojson(output, m, force=force)
    click.echo(f"{len(m)} crosses -> {output}")


from cli.export_colmap_cmd import colmap_cmd  # noqa: E402  (its own file)
from cli.export_mcap_cmd import mcap_cmd  # noqa: E402  (its own file)

main.add_command(colmap_cmd)
main.add_command(mcap_cmd)

if __name__ == "__main__":
    main()
