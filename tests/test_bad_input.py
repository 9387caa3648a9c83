"""Bad input through the real commands: one line naming the file and the problem, no traceback,
a non-zero exit, and no damaged or partial output (issue #6, section 3).

Every case of ``CASES`` sets up a small simulated drive with one thing wrong, runs the command
with click's CliRunner and checks the message; the signal tests interrupt the commands
(detect and simulate in a subprocess, once they have written a first file; solve in this process,
signalled from inside its bundle adjustment). The runtime localizer's own bad-input behaviour is at the end.

``uv run python tests/test_bad_input.py`` runs the cases and prints the table of
docs/bad-input.md (what was tried and exactly what the user sees).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import mrcal
import numpy as np
import pytest
from click.testing import CliRunner

from ceilnav.model.camera import Camera, Mount
from ceilnav.formats import (Detections, Map, write_calib, write_detections, write_drive,
                             write_map)
from ceilnav.model.odometry import OdometryNoise
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.odometry import simulate_odometry
from ceilnav.sim.trajectory import lawnmower
from ceilnav.sim.world import jittered_grid
from cli.calib_cmd import main as calib_main
from cli.export_cmd import main as export_main
from cli.localize_cmd import main as localize_main
from cli.survey_cmd import main as survey_main

ROOT = Path(__file__).parents[1]
GROUPS = {"survey": survey_main, "calib": calib_main, "localize": localize_main,
          "ceilnav-export": export_main}
CAM = Camera("LENSMODEL_OPENCV5", [600.0, 600.0, 320.0, 240.0, -0.2, 0.05, 0.0, 0.0, 0.0],
             (640, 480), mount=Mount(0.1, 0.02, 0.3), h_m=2.5)
SIGMA_PX, SIGMA_TH = 0.2, np.radians(0.3)


# =========================================================================== the drives
def _png(img) -> bytes:
    return cv2.imencode(".png", img)[1].tobytes()


def make_survey(folder: Path) -> dict:
    """A 5 x 4 grid of crosses 1.2 m apart, a lawnmower drive under it at 5 fps (317 frames),
    placeholder images (the detections are simulated), calib.yaml, det.csv, map.yaml."""
    rng = np.random.default_rng(3)
    xyt = jittered_grid(rng, 5, 4, 1.2, 0.2, origin=(1.0, 1.0))
    truth = lawnmower((0.5, 0.5), (5.5, 4.0), 1.2, fps=5)
    odo = simulate_odometry(truth, rng, OdometryNoise(), scale_error=0.005)
    det = simulate_detections(CAM, truth, xyt, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)
    t = 0.2 * np.arange(len(truth))
    drive = folder / "drive"
    drive.mkdir(parents=True)
    (drive / "f.png").write_bytes(_png(np.full((4, 4), 128, np.uint8)))
    write_drive(drive, t, ["f.png"] * len(t), np.c_[t, odo])
    write_calib(folder / "calib.yaml", CAM)
    write_detections(folder / "det.csv", Detections(t[det.frame], det.uv, det.theta))
    write_map(folder / "map.yaml", Map.from_arrays(xyt))
    return dict(xyt=xyt, t=t, odo=odo, det=det)


def make_bay(folder: Path, path: str = "bay") -> dict:
    """calib ceiling's simulated bay (ceilnav.sim.bay): drive, bay.yaml, det.csv and the
    lens as an mrcal .cameramodel."""
    from ceilnav.sim.bay import simulate_bay

    sim = simulate_bay(20, path=path)
    drive = folder / "drive"
    drive.mkdir(parents=True)
    (drive / "f.png").write_bytes(_png(np.full((4, 4), 255, np.uint8)))
    write_drive(drive, sim.drive.frame_times, ["f.png"] * len(sim.drive), sim.drive.odometry)
    write_map(folder / "bay.yaml", sim.known_map)
    write_detections(folder / "det.csv", sim.detections)
    cam = sim.camera
    mrcal.cameramodel(intrinsics=(cam.lensmodel, cam.intrinsics),
                      imagersize=cam.image_size).write(str(folder / "camera.cameramodel"))
    return dict(sim=sim)


def make_images(folder: Path, n_rows: int = 6) -> dict:
    """Three rendered frames of the simulated bay (with crosses), listed ``n_rows`` times over in
    frames.csv, and the true calib.yaml: what survey detect reads."""
    from ceilnav.sim.render import render_frame
    from ceilnav.sim.scenarios import build_scenario

    scn = build_scenario("bay", seed=0, fps=5)
    drive = folder / "drive"
    (drive / "img").mkdir(parents=True)
    names = []
    for k, i in enumerate((0, 40, 80)):
        img = render_frame(scn.camera, scn.truth[i], scn.scene, np.random.default_rng(i),
                           **scn.render)
        (drive / f"img/{k}.png").write_bytes(_png(img))
        names.append(f"img/{k}.png")
    names = [names[i % 3] for i in range(n_rows)]
    t = 0.2 * np.arange(n_rows)
    write_drive(drive, t, names, np.c_[t, np.zeros((n_rows, 3))])
    write_calib(folder / "calib.yaml", scn.camera)
    return dict(names=names)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return build_data(tmp_path_factory.mktemp("bad-input-data"))


def build_data(root: Path) -> dict:
    out = {}
    for name, make in (("survey", make_survey), ("bay", make_bay), ("images", make_images)):
        (root / name).mkdir()
        out[name] = (root / name, make(root / name))
    (root / "straight").mkdir()
    out["straight"] = (root / "straight", make_bay(root / "straight", path="straight"))
    (root / "recording").mkdir()
    out["recording"] = (root / "recording", make_recording(root / "recording"))
    return out


def make_recording(folder: Path) -> dict:
    """make_images' drive (18 frames of 3 rendered images, still odometry) and the same drive
    as a ROS 2 bag with MCAP storage and compressed images (rec/), written by rosbags."""
    from ceilnav.formats import read_drive
    from ceilnav.sim.recording import write_recording

    make_images(folder, n_rows=18)
    write_recording(read_drive(folder / "drive"), folder / "rec", "mcap", "compressed")
    return {}


def _rewrite_recording(d, **kw):
    """Replace d/rec by the drive written again with write_recording's options ``kw``."""
    from ceilnav.formats import read_drive
    from ceilnav.sim.recording import write_recording

    shutil.rmtree(d / "rec")
    write_recording(read_drive(d / "drive"), d / "rec", **kw)


def _as_recording(d):
    """d/drive (as changed) written as the ROS 2 bag d/rec."""
    from ceilnav.formats import read_drive
    from ceilnav.sim.recording import write_recording

    write_recording(read_drive(d / "drive"), d / "rec", "mcap", "compressed", stamp0_ns=0)


def _mcap(d) -> Path:
    return next((d / "rec").glob("*.mcap"))


def _flip_middle(p: Path):
    """Overwrite 64 bytes in the middle of a file (a damaged chunk; the index stays whole)."""
    data = bytearray(p.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 64] = bytes(64)
    p.write_bytes(bytes(data))


def rec_detect_args(d, rec="rec", extra=()):
    return ["survey", "detect", "--drive", d / rec, "--calib", d / "calib.yaml", "--jobs", "1",
            "-o", d / "out", *extra]


# =========================================================================== the cases
@dataclass
class Case:
    """One bad input: ``setup(d, info)`` changes a copy ``d`` of the data set ``dataset`` and
    returns the command line (a tool name of GROUPS first); the single line of output must hold
    every string of ``expect``; ``outputs`` (relative to d) must not be created (or, when they
    exist beforehand, must keep their bytes)."""

    id: str
    what: str
    dataset: str
    setup: object
    expect: tuple
    outputs: tuple = ("out",)
    exit_code: int = 2
    info: dict = field(default_factory=dict)


def _put(path: Path, data) -> None:
    """Write text or bytes; None, so that ``_put(...) or args`` reads as 'then'."""
    (path.write_bytes if isinstance(data, bytes) else path.write_text)(data)


def _rewrite(path: Path, fn):
    path.write_text(fn(path.read_text()))


def _lines(path: Path):
    return path.read_text().splitlines(keepends=True)


def solve_args(d, det="det.csv", extra=()):
    return ["survey", "solve", "--drive", d / "drive", "--calib", d / "calib.yaml",
            "--detections", d / det, "-o", d / "out", *extra]


def localize_args(d, extra=()):
    return ["localize", "--drive", d / "drive", "--calib", d / "calib.yaml", "--map",
            d / "map.yaml", "--detections", d / "det.csv", "-o", d / "out", *extra]


def ceiling_args(d, det="det.csv"):
    return ["calib", "ceiling", "--drive", d / "drive", "--map", d / "bay.yaml", "--intrinsics",
            d / "camera.cameramodel", "--detections", d / det, "-o", d / "out"]


def detect_args(d, extra=()):
    return ["survey", "detect", "--drive", d / "drive", "--calib", d / "calib.yaml", "--jobs",
            "1", "-o", d / "out", *extra]


def _frames(d, fn):
    _rewrite(d / "drive" / "frames.csv", fn)


def _swap_rows(text, i, j):
    rows = text.splitlines(keepends=True)
    rows[i], rows[j] = rows[j], rows[i]
    return "".join(rows)


def _dup_time(text):
    rows = text.splitlines(keepends=True)
    rows[6] = rows[5].split(",")[0] + "," + rows[6].split(",", 1)[1]
    return "".join(rows)


def _odometry(d, fn):
    p = d / "drive" / "odometry.csv"
    rows = _lines(p)
    p.write_text("".join(fn(rows)))


def _set_cell(rows, i, col, value):
    cells = rows[i].rstrip("\n").split(",")
    cells[col] = value
    rows[i] = ",".join(cells) + "\n"
    return rows


def _shift_from(rows, i, dx):
    """Odometry jumps by dx metres in x from row i on (a reset or a corrupt stream)."""
    for k in range(i, len(rows)):
        cells = rows[k].rstrip("\n").split(",")
        cells[1] = repr(float(cells[1]) + dx)
        rows[k] = ",".join(cells) + "\n"
    return rows


def _dets(d, info, rows, name="det.csv"):
    det, t = info["det"], info["t"]
    write_detections(d / name, Detections(t[det.frame[rows]], det.uv[rows], det.theta[rows]),
                     force=True)


def _collinear_bay(d, info):
    """Keep the known crosses of one row of the bay only (and their detections)."""
    from ceilnav.formats import read_detections, read_map

    sim = info["sim"]
    known = sim.known_map
    row = np.argsort(known.xyt[:, 1])[4:8]  # the second of the four rows
    write_map(d / "bay.yaml", Map.from_arrays(known.xyt[row]), force=True)
    det = read_detections(d / "det.csv")
    cam = sim.camera
    keep = np.zeros(len(det), bool)
    for i, tt in enumerate(sim.drive.frame_times):
        r = np.flatnonzero(np.abs(det.t - tt) < 1e-6)
        if len(r):
            q, _ = cam.project(sim.true_poses[i][None], known.xyt[row])
            dist = np.linalg.norm(det.uv[r, None] - q[None], axis=-1).min(1)
            keep[r[dist < 3.0]] = True
    write_detections(d / "det.csv", Detections(det.t[keep], det.uv[keep], det.theta[keep]),
                     force=True)


def _one_cross_bay(d, info):
    from ceilnav.formats import read_detections

    sim = info["sim"]
    det = read_detections(d / "det.csv")
    cam = sim.camera
    j = int(np.argmin(np.hypot(*sim.known_map.xyt[:, :2].T)))  # the cross over the bay's centre
    keep = np.zeros(len(det), bool)
    for i, tt in enumerate(sim.drive.frame_times):
        r = np.flatnonzero(np.abs(det.t - tt) < 1e-6)
        if len(r):
            q, _ = cam.project(sim.true_poses[i][None], sim.known_map.xyt[j][None])
            keep[r[np.linalg.norm(det.uv[r] - q, axis=-1) < 3.0]] = True
    write_detections(d / "det.csv", Detections(det.t[keep], det.uv[keep], det.theta[keep]),
                     force=True)


def _existing(d, name="out"):
    (d / name).write_text("precious\n")


def _survey_config(d, body):
    (d / "survey.yaml").write_text(f"format: ceilnav.survey-config\nversion: 1\n{body}\n")


CASES = [
    # ------------------------------------------------------------------ missing / unreadable
    Case("missing-drive", "drive folder that does not exist", "survey",
         lambda d, i: solve_args(d)[:3] + [d / "nodrive"] + solve_args(d)[4:],
         ("nodrive", "no such folder")),
    Case("missing-calib", "calibration file that does not exist", "survey",
         lambda d, i: (d / "calib.yaml").unlink() or solve_args(d), ("calib.yaml", "no such file")),
    Case("calib-is-folder", "a folder where the calibration file should be", "survey",
         lambda d, i: (d / "calib.yaml").unlink() or (d / "calib.yaml").mkdir() or solve_args(d),
         ("calib.yaml", "a directory")),
    Case("binary-map", "a map file of binary bytes (not UTF-8 text)", "survey",
         lambda d, i: _put(d / "map.yaml", bytes(range(256))) or localize_args(d),
         ("map.yaml", "UTF-8", "undecodable")),
    Case("missing-detections", "detections CSV that does not exist", "survey",
         lambda d, i: solve_args(d, det="nodet.csv"), ("nodet.csv", "no such file")),
    # ------------------------------------------------------------------ frames.csv
    Case("frames-empty", "an empty frames.csv (0 bytes)", "survey",
         lambda d, i: _put(d / "drive/frames.csv", "") or solve_args(d),
         ("frames.csv",)),
    Case("frames-header-only", "frames.csv with the header and no frame", "survey",
         lambda d, i: _put(d / "drive/frames.csv", "t,image\n") or solve_args(d),
         ("frames.csv",)),
    Case("frames-truncated", "frames.csv cut off in the middle of a row", "survey",
         lambda d, i: _frames(d, lambda s: s[:s.index("\n", 2000) + 4]) or solve_args(d),
         ("frames.csv", "line")),
    Case("frames-unsorted", "frames.csv with two rows swapped (times not increasing)", "survey",
         lambda d, i: _frames(d, lambda s: _swap_rows(s, 10, 11)) or solve_args(d),
         ("frames.csv", "line 11", "increasing")),
    Case("frames-duplicate-t", "frames.csv with a repeated timestamp", "survey",
         lambda d, i: _frames(d, _dup_time) or solve_args(d),
         ("frames.csv", "line 7", "increasing")),
    Case("frames-nan-t", "frames.csv with a NaN time", "survey",
         lambda d, i: _frames(d, lambda s: s.replace("\n0.4,", "\nnan,", 1)) or solve_args(d),
         ("frames.csv", "line 4", "finite")),
    # ------------------------------------------------------------------ images
    Case("image-missing", "frames.csv names an image that is not there", "survey",
         lambda d, i: _frames(d, lambda s: s.replace("f.png", "gone.png", 1)) or solve_args(d),
         ("frames.csv", "line 2", "gone.png", "missing")),
    Case("image-corrupt", "an image file that is not an image (survey detect)", "images",
         lambda d, i: _put(d / "drive/img/1.png", b"\x89PNG garbage") or detect_args(d),
         ("1.png", "corrupt")),
    Case("image-truncated", "a PNG cut off half way (survey detect)", "images",
         lambda d, i: _truncate(d / "drive/img/1.png") or detect_args(d),
         ("1.png", "corrupt")),
    Case("image-other-size", "an image of another size than the camera's (survey detect)",
         "images", lambda d, i: _resize(d / "drive/img/2.png") or detect_args(d),
         ("2.png", "640x480", "320x240")),
    Case("images-black", "every image all black (survey detect)", "images",
         lambda d, i: _blacken(d) or detect_args(d), ("drive", "no cross", "all black")),
    # ------------------------------------------------------------------ odometry
    Case("odometry-gap", "odometry with a 6 s gap during the drive (survey solve)", "survey",
         lambda d, i: _odometry(d, lambda r: r[:101] + r[131:]) or solve_args(d),
         ("odometry.csv", "2 pieces", "frames 0-99", "frames 130-316", "19.8-26 s")),
    Case("odometry-gap-localize", "odometry with a 6 s gap (localize)", "survey",
         lambda d, i: _odometry(d, lambda r: r[:101] + r[131:]) or localize_args(d),
         ("odometry.csv", "gaps", "30 frames")),
    Case("odometry-jump", "odometry that jumps 2 m between two samples", "survey",
         lambda d, i: _odometry(d, lambda r: _shift_from(r, 150, 2.0)) or solve_args(d),
         ("odometry.csv", "line 151", "jump")),
    Case("odometry-nan", "odometry with a NaN x", "survey",
         lambda d, i: _odometry(d, lambda r: _set_cell(r, 20, 1, "nan")) or solve_args(d),
         ("odometry.csv", "line 21, x", "finite")),
    Case("odometry-inf", "odometry with an infinite heading", "survey",
         lambda d, i: _odometry(d, lambda r: _set_cell(r, 20, 3, "inf")) or solve_args(d),
         ("odometry.csv", "line 21, theta", "finite")),
    Case("odometry-short", "odometry that ends before the frames do", "survey",
         lambda d, i: _odometry(d, lambda r: r[:200]) or solve_args(d),
         ("odometry.csv", "covering the time")),
    # ------------------------------------------------------------------ formats and values
    Case("map-unknown-format", "a map whose format is not ceilnav.map", "survey",
         lambda d, i: _rewrite(d / "map.yaml", lambda s: s.replace(
             "format: ceilnav.map", "format: floorplan.v2")) or localize_args(d),
         ("map.yaml", "format", "'ceilnav.map'", "floorplan.v2")),
    Case("map-unknown-version", "a map of version 7", "survey",
         lambda d, i: _rewrite(d / "map.yaml", lambda s: s.replace(
             "version: 1", "version: 7")) or localize_args(d), ("map.yaml", "version 1", "7")),
    Case("calib-unknown-version", "a calibration of version 2", "survey",
         lambda d, i: _rewrite(d / "calib.yaml", lambda s: s.replace(
             "version: 1", "version: 2")) or solve_args(d), ("calib.yaml", "version")),
    Case("calib-not-yaml", "a calibration that is not YAML (a CSV)", "survey",
         lambda d, i: _put(d / "calib.yaml", (d / "det.csv").read_text()) or solve_args(d),
         ("calib.yaml",)),
    Case("calib-nan", "a calibration with h_m: .nan", "survey",
         lambda d, i: _rewrite(d / "calib.yaml", lambda s: _yaml_set(s, "h_m", ".nan"))
         or solve_args(d), ("calib.yaml", "h_m", "finite")),
    Case("map-inf", "a map with an infinite cross position", "survey",
         lambda d, i: _rewrite(d / "map.yaml", lambda s: _yaml_set(s, "x", ".inf"))
         or localize_args(d), ("map.yaml", "landmarks[0].x", "finite")),
    Case("detections-nan", "detections with a NaN u", "survey",
         lambda d, i: _rewrite(d / "det.csv", lambda s: _csv_cell(s, 5, 1, "nan"))
         or solve_args(d), ("det.csv", "line 6, u", "finite")),
    Case("detections-inf", "detections with an infinite angle", "survey",
         lambda d, i: _rewrite(d / "det.csv", lambda s: _csv_cell(s, 5, 3, "-inf"))
         or solve_args(d), ("det.csv", "line 6, theta", "finite")),
    Case("detections-wrong-times", "detections at times that are no frame's", "survey",
         lambda d, i: _rewrite(d / "det.csv", lambda s: _csv_cell(s, 5, 0, "0.1234"))
         or solve_args(d), ("det.csv", "line 6, t", "the time of a frame")),
    Case("config-typo", "a settings file with a misspelt key", "survey",
         lambda d, i: _survey_config(d, "solve: {huber: 2}") or solve_args(
             d, extra=["--config", d / "survey.yaml"]), ("survey.yaml", "solve.huber")),
    Case("config-bad-value", "a settings file with a negative threshold", "survey",
         lambda d, i: _survey_config(d, "solve: {huber_k: -1}") or solve_args(
             d, extra=["--config", d / "survey.yaml"]),
         ("survey.yaml", "solve.huber_k", "a number > 0", "-1")),
    Case("config-is-detector-file", "a detector settings file given as --config", "images",
         lambda d, i: _put(d / "detector.yaml", (ROOT / "sample_configs/detector.yaml")
                           .read_text()) or detect_args(d, ["--config", d / "detector.yaml"]),
         ("detector.yaml", "'ceilnav.survey-config'", "--detector-config")),
    Case("detector-config-typo", "a detector settings file with a misspelt key", "images",
         lambda d, i: _put(d / "det.yaml", "format: ceilnav.detector-config\nversion: 1\n"
                           "polarty: dark\n")
         or detect_args(d, ["--detector-config", d / "det.yaml"]), ("det.yaml", "polarty")),
    Case("localizer-config-bad", "a localizer settings file with kidnap_frames: 0", "survey",
         lambda d, i: _put(d / "loc.yaml", "format: ceilnav.localizer-config\nversion: 1\n"
                           "kidnap_frames: 0\n")
         or localize_args(d, ["--config", d / "loc.yaml"]),
         ("loc.yaml", "kidnap_frames", "an integer >= 1", "0")),
    Case("localize-sigma-px-negative", "localize --sigma-px -1", "survey",
         lambda d, i: localize_args(d, ["--sigma-px", "-1"]), ("--sigma-px", "-1")),
    # ------------------------------------------------------------------ degenerate data
    Case("survey-no-cross", "no cross seen in the whole drive (survey solve)", "survey",
         lambda d, i: _dets(d, i, np.zeros(0, int)) or solve_args(d),
         ("det.csv", "no crosses detected")),
    Case("survey-one-cross", "one cross seen in the whole drive (survey solve)", "survey",
         lambda d, i: _dets(d, i, np.flatnonzero(i["det"].landmark == i["det"].landmark[0]))
         or solve_args(d), ("det.csv", "only one cross", "at least 2")),
    Case("ceiling-no-cross", "no cross seen in the calibration drive", "bay",
         lambda d, i: _put(d / "det.csv", "t,u,v,theta\n") or ceiling_args(d),
         ("det.csv", "no crosses")),
    Case("ceiling-one-cross", "one known cross seen in the calibration drive", "bay",
         lambda d, i: _one_cross_bay(d, i) or ceiling_args(d),
         ("det.csv", "two crosses at once")),
    Case("ceiling-no-rotation", "a calibration drive without any rotation", "straight",
         lambda d, i: ceiling_args(d), ("drive", "rotat")),
    Case("localize-no-cross", "no cross seen in the whole drive (localize)", "survey",
         lambda d, i: _dets(d, i, np.zeros(0, int)) or localize_args(d),
         ("det.csv", "no cross")),
    # ------------------------------------------------------------------ outputs
    Case("exists-solve", "survey solve onto an existing map, without --force", "survey",
         lambda d, i: _existing(d) or solve_args(d), ("out", "already exists", "--force")),
    Case("exists-localize", "localize onto an existing poses.csv, without --force", "survey",
         lambda d, i: _existing(d) or localize_args(d), ("out", "already exists", "--force")),
    Case("exists-detect", "survey detect onto an existing CSV, without --force", "images",
         lambda d, i: _existing(d) or detect_args(d), ("out", "already exists", "--force")),
    Case("exists-ceiling", "calib ceiling onto an existing calib.yaml, without --force", "bay",
         lambda d, i: _existing(d) or ceiling_args(d), ("out", "already exists", "--force")),
    Case("exists-export", "ceilnav-export map-csv onto an existing file, without --force",
         "survey", lambda d, i: _existing(d) or ["ceilnav-export", "map-csv", d / "map.yaml",
                                                  "-o", d / "out"],
         ("out", "already exists", "--force")),
    Case("output-is-folder", "an output path that is a folder", "survey",
         lambda d, i: (d / "out").mkdir() or solve_args(d), ("out", "is a directory")),
    # ------------------------------------------------------------------ recordings
    Case("recording-truncated", "a ROS 2 bag whose .mcap is cut off half way", "recording",
         lambda d, i: _truncate(_mcap(d)) or rec_detect_args(d),
         ("rec", "truncated", "end magic")),
    Case("recording-truncated-file", "a bare .mcap file cut off half way", "recording",
         lambda d, i: _truncate(_mcap(d)) or rec_detect_args(d, _mcap(d).relative_to(d)),
         ("rec.mcap", "truncated")),
    Case("recording-not-a-bag", "a .bag file that holds no ROS bag", "recording",
         lambda d, i: _put(d / "x.bag", b"not a bag\n" * 50) or rec_detect_args(d, "x.bag"),
         ("x.bag", "magic")),
    Case("recording-damaged-chunk", "a recording with a damaged chunk (index intact)",
         "recording", lambda d, i: _flip_middle(_mcap(d)) or rec_detect_args(d),
         ("rec", "/camera/image_raw/compressed", "damaged")),
    Case("recording-wrong-type", "--image-topic naming an odometry topic", "recording",
         lambda d, i: rec_detect_args(d, extra=["--image-topic", "/odom"]),
         ("rec", "/odom", "sensor_msgs/Image or sensor_msgs/CompressedImage",
          "nav_msgs/msg/Odometry")),
    Case("recording-no-such-topic", "--odom-topic naming a topic the recording lacks",
         "recording", lambda d, i: rec_detect_args(d, extra=["--odom-topic", "/wheel_odom"]),
         ("rec", "/wheel_odom", "no such topic", "/odom (nav_msgs/msg/Odometry, 18)")),
    Case("recording-two-cameras", "two image topics and no --image-topic", "recording",
         lambda d, i: _rewrite_recording(d, extra_topics=True) or rec_detect_args(d),
         ("rec", "--image-topic", "/camera/image_raw/compressed (sensor_msgs/msg/"
          "CompressedImage, 18)", "/rear_camera/image_raw/compressed")),
    Case("recording-unknown-encoding", "raw images in an encoding ceilnav does not convert "
         "(yuv422)", "recording",
         lambda d, i: _rewrite_recording(d, images="mono8", encoding_as="yuv422")
         or rec_detect_args(d), ("rec", "/camera/image_raw: message 0", "'yuv422'")),
    Case("recording-stamps-backwards", "an image whose header stamp goes back 0.5 s",
         "recording", lambda d, i: _rewrite_recording(d, stamp_shift_ns={5: -500_000_000})
         or rec_detect_args(d), ("rec", "/camera/image_raw/compressed: message 5",
                                 "stamps that increase")),
    Case("recording-no-odometry", "a recording without odometry (no Odometry topic, no tf)",
         "recording", lambda d, i: _rewrite_recording(d, odometry=None) or rec_detect_args(d),
         ("rec", "nav_msgs/Odometry", "odom -> base_link")),
    Case("recording-odometry-gap", "a recording whose odometry stops for 6 s (survey solve)",
         "survey", lambda d, i: _odometry(d, lambda r: r[:101] + r[131:])
         or _as_recording(d) or ["survey", "solve", "--drive", d / "rec", "--calib",
                                 d / "calib.yaml", "--detections", d / "det.csv", "-o", d / "out"],
         ("rec: /odom", "2 pieces", "frames 0-99", "frames 130-316")),
    Case("recording-topic-for-folder", "--image-topic given for a drive folder", "recording",
         lambda d, i: detect_args(d, ["--image-topic", "/camera/image_raw"]),
         ("drive", "a ROS bag or MCAP recording", "a drive folder")),
]


def _truncate(p: Path):
    data = p.read_bytes()
    p.write_bytes(data[:len(data) // 2])


def _resize(p: Path):
    img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
    p.write_bytes(_png(cv2.resize(img, (320, 240))))


def _blacken(d: Path):
    for p in (d / "drive" / "img").glob("*.png"):
        p.write_bytes(_png(np.zeros((480, 640), np.uint8)))


def _yaml_set(text: str, key: str, value: str) -> str:
    """Replace the value of the first ``key: ...`` of a YAML text (block or flow style)."""
    import re

    out, n = re.subn(rf"(?<![\w.]){key}: [^,}}\n]+", f"{key}: {value}", text, count=1)
    assert n == 1, key
    return out


def _csv_cell(text: str, row: int, col: int, value: str) -> str:
    rows = text.splitlines(keepends=True)
    return "".join(_set_cell(rows, row, col, value))


# =========================================================================== running a case
def run_case(case: Case, data: dict, workdir: Path):
    """Copy the data set, apply the change, run the command; returns (result, setup d)."""
    src, info = data[case.dataset]
    d = workdir / case.id
    shutil.copytree(src, d)
    args = [str(a) for a in case.setup(d, info)]
    before = {o: (d / o).read_bytes() for o in case.outputs if (d / o).is_file()}
    r = CliRunner().invoke(GROUPS[args[0]], args[1:])
    r.args_text = [a for a in args if not a.startswith(("/", "-"))]  # tool, subcommand
    return r, d, before


def message(r) -> str:
    """What the user reads on stderr, without progress bars (tqdm's lines end in '\\r')."""
    text = r.stderr or r.output
    keep = [x.strip() for x in text.replace("\r", "\n").split("\n")]
    return "\n".join(x for x in keep if x and not ("it/s]" in x or "%|" in x
                                                   or "s/it]" in x or x.endswith("?it/s]")))


def check_case(case: Case, r, d: Path, before: dict) -> str:
    out = r.output
    assert r.exit_code == case.exit_code, (r.exit_code, out, r.exc_info)
    assert isinstance(r.exception, SystemExit), r.exc_info  # no exception escaped
    assert "Traceback" not in out
    line = message(r)
    assert "\n" not in line, line
    assert line.startswith("error: "), line
    for part in case.expect:
        assert part in line, (part, line)
    for o in case.outputs:  # no partial output; an existing file keeps its bytes
        p = d / o
        if o in before:
            assert p.read_bytes() == before[o]
        else:
            assert not p.is_file(), f"{o} was written"
    leftovers = [p for p in d.rglob(".*.tmp")]
    assert not leftovers, leftovers
    return line


# the detector over a drive, a whole survey, a whole calibration
SLOW_CASES = {"images-black", "survey-one-cross", "ceiling-no-rotation"}


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c.id in SLOW_CASES
                                  else c for c in CASES], ids=[c.id for c in CASES])
def test_bad_input(case, data, tmp_path):
    r, d, before = run_case(case, data, tmp_path)
    check_case(case, r, d, before)


def test_every_case_is_in_the_docs_table():
    doc = (ROOT / "docs" / "bad-input.md").read_text()
    for case in CASES:
        assert f"`{case.id}`" in doc, case.id


ACCEPTED = []  # (id, what, command, exit code, last line), for the docs table


def _accepted(id_, what, cmd, r, pick):
    """A degenerate input that is no error: exit 0; the line holding ``pick`` goes in the table."""
    assert r.exit_code == 0, r.output
    assert "Traceback" not in r.output
    ACCEPTED.append((id_, what, cmd, 0, next(x for x in r.stdout.splitlines() if pick in x)))


def test_collinear_crosses_are_a_valid_survey(data, tmp_path):
    """A corridor: every cross on one line is a survey like any other (odometry and the cross
    angles fix the poses); it succeeds and writes the map."""
    from ceilnav.formats import read_map

    src, info = data["survey"]
    d = tmp_path / "s"
    shutil.copytree(src, d)
    xyt, det = info["xyt"], info["det"]
    row = np.argsort(xyt[:, 1])[:5]
    _dets(d, info, np.flatnonzero(np.isin(det.landmark, row)))
    r = CliRunner().invoke(survey_main, [str(a) for a in solve_args(d)[1:]])
    _accepted("survey-collinear", "all crosses seen on one line (a corridor)", "survey solve", r,
              "landmarks:")
    lmap = read_map(d / "out")
    assert len(lmap) == 5
    # the gauge is the first pose (at its odometry reading): compare the spacings along the row
    np.testing.assert_allclose(np.sort(lmap.xyt[:, 0] - lmap.xyt[:, 0].min()),
                               np.sort(xyt[row, 0] - xyt[row, 0].min()), atol=0.02)


@pytest.mark.slow
def test_collinear_known_crosses_still_calibrate(data, tmp_path):
    """calib ceiling with the known crosses of one row only: rotations in place still fix the
    mount and the tilt; the result is right."""
    from ceilnav.formats import read_calib

    src, info = data["bay"]
    d = tmp_path / "b"
    shutil.copytree(src, d)
    _collinear_bay(d, info)
    r = CliRunner().invoke(calib_main, [str(a) for a in ceiling_args(d)[1:]])
    _accepted("ceiling-collinear", "all known crosses on one line", "calib ceiling", r,
              "detections used")
    cam, back = info["sim"].camera, read_calib(d / "out").camera
    assert np.hypot(back.mount.x - cam.mount.x, back.mount.y - cam.mount.y) < 0.003


# =========================================================================== interrupted runs
def _wait_for_handler(proc, timeout=120.0):
    """Wait until the command body runs: user_errors has installed its SIGTERM handler
    (bit 15 of SigCgt in /proc/PID/status)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            return False
        try:
            status = Path(f"/proc/{proc.pid}/status").read_text()
        except FileNotFoundError:
            return False
        caught = int(next(x for x in status.splitlines() if x.startswith("SigCgt")).split()[1],
                     16)
        if caught & (1 << (signal.SIGTERM - 1)):
            return True
        time.sleep(0.05)
    return False


def _interrupt(cmd, sig, wait_for=None, group=False, timeout=120.0):
    """Run ``cmd`` (python -m ...), send ``sig`` mid-way, return (returncode, stderr)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", *cmd], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        assert _wait_for_handler(proc), proc.communicate()
        end = time.monotonic() + timeout
        while wait_for is not None and not wait_for() and time.monotonic() < end:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        time.sleep(0.3)
        assert proc.poll() is None, "finished before the signal: make the run longer"
        if group:
            os.killpg(proc.pid, sig)  # like Ctrl-C in a terminal: the workers get it too
        else:
            proc.send_signal(sig)
        _, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err


def _check_interrupted(code, err, folder: Path, outputs, sig=signal.SIGTERM):
    assert code == 128 + sig, (code, err)
    assert "Traceback" not in err, err
    line = err.strip().splitlines()[-1]
    assert "interrupted" in line and "run the same command again" in line, err
    assert len([x for x in err.strip().splitlines() if x.strip()]) == 1, err
    for o in outputs:
        assert not (folder / o).exists(), o
    assert not list(folder.rglob(".*.tmp")), list(folder.rglob(".*.tmp"))
    return line


INTERRUPTS = []  # (what, the line the user saw), for the docs table


@pytest.mark.slow
def test_sigint_to_survey_detect_with_workers(tmp_path):
    """Ctrl-C (SIGINT to the whole process group) while two worker processes detect."""
    d = tmp_path / "images"
    d.mkdir()
    make_images(d, n_rows=600)
    dbg = d / "debug"
    code, err = _interrupt(["cli.survey_cmd", "detect", "--drive", str(d / "drive"), "--calib",
                            str(d / "calib.yaml"), "--jobs", "2", "--debug-dir", str(dbg),
                            "-o", str(d / "det.csv")], signal.SIGINT,
                           wait_for=lambda: dbg.is_dir() and any(dbg.glob("*.png")), group=True)
    INTERRUPTS.append(("`survey detect --jobs 2`, Ctrl-C (SIGINT to the process group)",
                       _check_interrupted(code, err, d, ["det.csv"], signal.SIGINT)))


@pytest.mark.slow
def test_sigterm_to_survey_simulate(tmp_path):
    out = tmp_path / "sim"
    images = out / "drive" / "images"
    code, err = _interrupt(["cli.survey_cmd", "simulate", "bay", str(out), "--jobs", "1"],
                           signal.SIGTERM,
                           wait_for=lambda: images.is_dir() and len(list(images.glob("*"))) >= 2)
    INTERRUPTS.append(("`survey simulate bay OUT`, SIGTERM while rendering",
                       _check_interrupted(code, err, out, [
                           "drive/frames.csv", "truth/map.yaml", "truth/calib.yaml",
                           "truth/poses.csv", "truth/detections.csv"])))


def test_sigterm_to_survey_solve(data, tmp_path):
    """SIGTERM while the bundle adjustment runs. Deterministic: the first build of the normal
    equations sends the signal to this process (the solve of this small drive takes a fraction
    of a second, so a signal from outside on a timer can arrive after it has finished)."""
    from unittest import mock

    from survey.solve.ba import _Linearizer

    src, _ = data["survey"]
    d = tmp_path / "s"
    shutil.copytree(src, d)
    build, sent = _Linearizer.normal, []

    def normal_then_sigterm(self, *args, **kwargs):
        if not sent:
            sent.append(True)
            os.kill(os.getpid(), signal.SIGTERM)  # handled at the next bytecode: mid-solve
        return build(self, *args, **kwargs)

    with mock.patch.object(_Linearizer, "normal", normal_then_sigterm):
        r = CliRunner().invoke(survey_main, [str(a) for a in solve_args(
            d, extra=["--poses", d / "poses.csv", "--pose-covariances"])[1:]])
    assert sent, "the bundle adjustment never built its normal equations"
    INTERRUPTS.append(("`survey solve ...`, SIGTERM while solving",
                       _check_interrupted(r.exit_code, r.stderr, d, ["out", "poses.csv"])))


# =========================================================================== the localizer
def _loc_drive(seed, size=(6, 4)):
    from ceilnav.localize.localizer import LocalizerConfig

    rng = np.random.default_rng(seed)
    xyt = jittered_grid(rng, 8, 7, 1.2, 0.2)
    truth = lawnmower((1.0, 1.0), size, 1.5, fps=10)
    odo = simulate_odometry(truth, rng, OdometryNoise())
    cfg = LocalizerConfig(sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)
    return rng, xyt, truth, odo, cfg


def _run_localizer(loc, truth, odo, frames):
    """frames(i) -> (uv, theta); odo[i] may be None."""
    outs = []
    for i in range(len(truth)):
        uv, th = frames(i)
        outs.append(loc.step(0.1 * i, odo[i], uv, th))
    return outs


def _err(o, truth_i):
    return np.hypot(*(o.pose[:2] - truth_i[:2]))


NEES_CONFIDENT_WRONG = 25.0  # chi-square, 3 dof: p = 1.4e-5 for an honest filter


def _never_confidently_wrong(outs, truth):
    """Whenever the localizer says ok, the truth is inside its own covariance: the NEES
    e^T C^-1 e stays below NEES_CONFIDENT_WRONG (an error of 5 sigma)."""
    for i, o in enumerate(outs):
        if o.status == "ok":
            e = o.pose - truth[i]
            e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
            nees = float(e @ np.linalg.solve(o.cov, e))
            assert nees < NEES_CONFIDENT_WRONG, (i, nees, _err(o, truth[i]))


def _burst_run(seed, n_false):
    """Frames 60-69 with ``n_false`` false crosses each (a reflection, a tiled pattern)."""
    from ceilnav.localize.localizer import Localizer

    rng, xyt, truth, odo, cfg = _loc_drive(seed)
    det = simulate_detections(CAM, truth, xyt, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)
    w, h = CAM.image_size

    def frames(i):
        r = det.rows_of(i)
        uv, th = det.uv[r], det.theta[r]
        if 60 <= i < 70:
            fuv = rng.uniform([30, 30], [w - 30, h - 30], (n_false, 2))
            uv, th = np.r_[uv, fuv], np.r_[th, rng.uniform(0, np.pi / 2, n_false)]
        return uv, th

    return truth, _run_localizer(Localizer(xyt, CAM, config=cfg), truth, odo, frames)


@pytest.mark.parametrize("seed", [21, 22])
def test_localizer_burst_of_false_detections(seed):
    """Ten frames with 5 false crosses each among the true ones: no confident wrong pose
    (it says 'lost' in the burst), and back to ok within a few frames."""
    truth, outs = _burst_run(seed, 5)
    _never_confidently_wrong(outs, truth)
    after = [i for i in range(70, len(truth)) if outs[i].status == "ok"]
    assert after and after[0] <= 73
    assert _err(outs[-1], truth[-1]) < 0.003


def test_localizer_heavy_burst_of_false_detections():
    """Ten frames with 25 false crosses each among the 2-5 true ones: no confident wrong pose;
    the tracked hypothesis keeps its true crosses through the burst, and after it the localizer
    is ok and within millimetres of the truth (a localizer lost in every frame fails here)."""
    truth, outs = _burst_run(21, 25)
    _never_confidently_wrong(outs, truth)
    burst, after = range(60, 70), range(70, len(truth))
    assert sum(outs[i].status == "ok" for i in burst) >= 8
    ok_after = [i for i in after if outs[i].status == "ok"]
    assert ok_after and ok_after[0] <= 73
    assert len(ok_after) >= 0.95 * len(after)
    assert max(_err(outs[i], truth[i]) for i in ok_after) < 0.005
    assert outs[-1].status == "ok" and _err(outs[-1], truth[-1]) < 0.003


def test_localizer_cross_removed_since_the_survey():
    """A cross in the map is gone from the ceiling (and a new one, not in the map, is up):
    the localizer stays right and confident under it."""
    from ceilnav.localize.localizer import Localizer

    rng, xyt, truth, odo, cfg = _loc_drive(22)
    # the map cross the drive sees most: removed from the ceiling
    det0 = simulate_detections(CAM, truth, xyt, np.random.default_rng(0))
    removed = int(np.bincount(det0.landmark).argmax())
    ceiling = np.delete(xyt, removed, axis=0)
    ceiling = np.r_[ceiling, [[xyt[removed, 0] + 0.5, xyt[removed, 1] + 0.3, 0.4]]]
    det = simulate_detections(CAM, truth, ceiling, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)
    outs = _run_localizer(Localizer(xyt, CAM, config=cfg), truth, odo,
                          lambda i: (det.uv[det.rows_of(i)], det.theta[det.rows_of(i)]))
    _never_confidently_wrong(outs, truth)
    assert np.mean([o.status == "ok" for o in outs]) > 0.95


def test_localizer_odometry_stops_and_comes_back():
    """The odometry stream stops (None) for 4 s while the robot drives on, under the crosses:
    the localizer tracks on the crosses alone, never confidently wrong, and goes on after."""
    from ceilnav.localize.localizer import Localizer

    rng, xyt, truth, odo, cfg = _loc_drive(23)
    det = simulate_detections(CAM, truth, xyt, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)
    odo_in = [None if 80 <= i < 120 else odo[i] for i in range(len(truth))]
    outs = _run_localizer(Localizer(xyt, CAM, config=cfg), truth, odo_in,
                          lambda i: (det.uv[det.rows_of(i)], det.theta[det.rows_of(i)]))
    _never_confidently_wrong(outs, truth)
    assert np.mean([outs[i].status == "ok" for i in range(80, 120)]) > 0.8
    assert outs[-1].status == "ok" and _err(outs[-1], truth[-1]) < 0.003


def test_localizer_frozen_odometry():
    """The odometry freezes at one reading (a hung driver) for 4 s while the robot drives on:
    the crosses contradict it; never a confident wrong pose, and ok again after."""
    from ceilnav.localize.localizer import Localizer

    rng, xyt, truth, odo, cfg = _loc_drive(24)
    det = simulate_detections(CAM, truth, xyt, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)
    frozen = odo.copy()
    frozen[80:120] = odo[80]
    outs = _run_localizer(Localizer(xyt, CAM, config=cfg), truth, list(frozen),
                          lambda i: (det.uv[det.rows_of(i)], det.theta[det.rows_of(i)]))
    _never_confidently_wrong(outs, truth)
    assert outs[-1].status == "ok" and _err(outs[-1], truth[-1]) < 0.003


def _blind_run(seed, with_odometry):
    """Frames 60-119 (6 s, 3 m of driving) without a single detection, with or without
    odometry."""
    from ceilnav.localize.localizer import Localizer

    rng, xyt, truth, odo, cfg = _loc_drive(seed)
    det = simulate_detections(CAM, truth, xyt, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)
    blind = range(60, 120)
    odo_in = [None if (i in blind and not with_odometry) else odo[i] for i in range(len(truth))]

    def frames(i):
        if i in blind:
            return np.zeros((0, 2)), np.zeros(0)
        r = det.rows_of(i)
        return det.uv[r], det.theta[r]

    return truth, _run_localizer(Localizer(xyt, CAM, config=cfg), truth, odo_in, frames)


def test_localizer_blind_for_6_s_on_odometry_then_back():
    """No detection for 6 s: dead reckoning with a growing, honest covariance; back to a
    millimetre pose when the crosses return."""
    truth, outs = _blind_run(25, with_odometry=True)
    _never_confidently_wrong(outs, truth)
    sig = [np.sqrt(outs[i].cov[0, 0] + outs[i].cov[1, 1]) for i in (60, 119)]
    assert sig[1] > 3 * sig[0]
    back = [i for i in range(120, len(truth)) if outs[i].status == "ok"
            and _err(outs[i], truth[i]) < 0.003]
    assert back and back[0] <= 123


def test_localizer_blind_without_odometry_reports_lost_then_recovers():
    """Neither detections nor odometry for 6 s: the belief should dissolve to 'lost' (not a
    confident stale pose), and relocalize when the crosses come back."""
    truth, outs = _blind_run(25, with_odometry=False)
    _never_confidently_wrong(outs, truth)
    assert outs[119].status == "lost"
    back = [i for i in range(120, len(truth)) if outs[i].status == "ok"]
    assert back and back[0] <= 125 and _err(outs[back[0]], truth[back[0]]) < 0.005


# =========================================================================== the docs table
def table(results, interrupts, accepted) -> str:
    """The markdown table of docs/bad-input.md from (case, line) pairs."""
    rows = ["| case | what was wrong | command | exit | what the user sees |",
            "|---|---|---|---|---|"]
    for case, line, cmd in results:
        rows.append(f"| `{case.id}` | {case.what} | `{cmd}` | {case.exit_code} | "
                    f"`{line.replace('|', '/')}` |")
    for id_, what, cmd, code, line in accepted:
        rows.append(f"| `{id_}` | {what} (accepted) | `{cmd}` | {code} | `{line}` |")
    for what, line in interrupts:
        code = 130 if "SIGINT" in what else 143
        rows.append(f"| `interrupt` | {what} | | {code} | `{line}` |")
    return "\n".join(rows) + "\n"


def main():
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        (root / "data").mkdir()
        data = build_data(root / "data")
        results = []
        for case in CASES:
            r, d, before = run_case(case, data, root / "runs")
            line = check_case(case, r, d, before)
            line = line.replace(str(d) + "/", "").replace(str(d), ".")
            results.append((case, line, " ".join(r.args_text[:2])))
        for k, test in enumerate((test_collinear_crosses_are_a_valid_survey,
                                  test_collinear_known_crosses_still_calibrate,
                                  test_sigterm_to_survey_solve)):
            (root / f"t{k}").mkdir()
            test(data, root / f"t{k}")
        for k, test in enumerate((test_sigint_to_survey_detect_with_workers,
                                  test_sigterm_to_survey_simulate)):
            (root / f"u{k}").mkdir()
            test(root / f"u{k}")
        accepted = [(i, w, c, code, line.replace(str(root) + "/", ""))
                    for i, w, c, code, line in ACCEPTED]
        print(table(results, INTERRUPTS, accepted), end="")


if __name__ == "__main__":
    main()
