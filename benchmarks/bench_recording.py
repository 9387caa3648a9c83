"""`survey detect` from a recording against the same drive as a folder, frames per second.

The drive: the simulated building at 2 fps (its first ``--frames`` frames, 640 x 480, rendered),
its frames stored as JPEG files (quality 95) in a drive folder, and the same JPEG bytes as
``sensor_msgs/CompressedImage`` in a ROS 2 bag with MCAP storage (rosbags' writer, with the
odometry on /odom beside them). Both go through the whole command in
this process (``survey detect --drive X --calib calib.yaml --config detector.yaml --jobs 2``:
reading the drive, checking the images, detecting in two worker processes, writing the CSV),
alternately, ``--rounds`` times each after a warm-up run; the best time of each is reported, with the check that both
wrote the same detections.

    uv run python benchmarks/bench_recording.py [--frames 120] [--rounds 2] [--jobs 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from click.testing import CliRunner

from ceilnav.formats import read_drive, write_drive
from ceilnav.sim.recording import write_recording
from ceilnav.sim.scenarios import build_scenario, write_scenario
from cli.survey_cmd import main as survey_main

ROOT = Path(__file__).parents[1]


def make_drives(root: Path, n: int) -> tuple[Path, Path, Path]:
    """(JPEG drive folder, MCAP bag folder, calib.yaml) of the first n frames."""
    scn = build_scenario("building", seed=3, fps=2.0)
    scn = dataclasses.replace(scn, t=scn.t[:n], truth=scn.truth[:n], odometry=scn.odometry[:n])
    write_scenario(scn, root / "sim", seed=3)
    png = read_drive(root / "sim" / "drive")
    folder = root / "jpeg-drive"
    (folder / "images").mkdir(parents=True)
    names = []
    for i, p in enumerate(png.image_paths):
        name = f"images/frame_{i:05d}.jpg"
        ok, buf = cv2.imencode(".jpg", png.load_image(i), [cv2.IMWRITE_JPEG_QUALITY, 95])
        (folder / name).write_bytes(buf.tobytes())
        names.append(name)
    write_drive(folder, png.frame_times, names, png.odometry)
    bag = write_recording(read_drive(folder), root / "run", "mcap", "compressed", stamp0_ns=0)
    return folder, bag, root / "sim" / "truth" / "calib.yaml"


def detect_seconds(drive: Path, calib: Path, out: Path, jobs: int) -> float:
    if out.exists():
        out.unlink()
    t0 = time.perf_counter()
    r = CliRunner().invoke(survey_main, ["detect", "--drive", str(drive), "--calib", str(calib),
                                         "--config", str(ROOT / "sample_configs/detector.yaml"),
                                         "--jobs", str(jobs), "-o", str(out)])
    dt = time.perf_counter() - t0
    assert r.exit_code == 0, r.output
    return dt


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        folder, bag, calib = make_drives(root, args.frames)
        size = sum(p.stat().st_size for p in (folder / "images").iterdir())
        mcap = sum(p.stat().st_size for p in bag.glob("*.mcap"))
        print(f"{args.frames} frames 640x480: JPEG files {size / 1e6:.1f} MB, "
              f"MCAP {mcap / 1e6:.1f} MB")
        times = {"folder": [], "mcap": []}
        outs = {"folder": root / "det-folder.csv", "mcap": root / "det-mcap.csv"}
        detect_seconds(folder, calib, outs["folder"], args.jobs)  # warm-up: imports, caches
        for _ in range(args.rounds):
            for name, drive in (("folder", folder), ("mcap", bag)):
                times[name].append(detect_seconds(drive, calib, outs[name], args.jobs))
        same = outs["folder"].read_text() == outs["mcap"].read_text()
        for name in times:
            best = min(times[name])
            print(f"survey detect from the {name:6s}: {args.frames / best:6.1f} frames/s "
                  f"(best of {args.rounds}: {best:.2f} s; all: "
                  f"{', '.join(f'{t:.2f}' for t in times[name])} s)")
        ratio = min(times["folder"]) / min(times["mcap"])
        print(f"MCAP / folder speed: {ratio:.2f}; same detections: {same}")


if __name__ == "__main__":
    main()
