"""Ready-made simulated worlds: what `survey simulate SCENARIO OUTDIR` writes.

Each scenario is a camera, a ceiling (CeilingScene), a drive (true poses, wheel odometry with
drift) and, for ``board``, calibration-board images instead. ``write_scenario`` renders the frames
(in parallel) into a drive folder in the documented format, plus the truth in the project's
formats:

    OUTDIR/drive/frames.csv, odometry.csv, images/frame_00000.png ...
    OUTDIR/truth/map.yaml         the crosses (with their heights)
    OUTDIR/truth/calib.yaml       the true calibration
    OUTDIR/truth/poses.csv        the true robot poses per frame (status ok, zero covariance)
    OUTDIR/truth/detections.csv   the projected centres of every whole cross per frame (+ id)

Scenarios (deterministic from the seed):

- ``bay``: a calibration bay, 12 surveyed crosses about 1 m apart; rotations in place and driving.
- ``building``: a small building, 8 x 6 crosses 1.2 m apart; a lawnmower sweep, back to the start.
- ``multi-height``: the building with a bulkhead (lower) and a recess (higher) ceiling.
- ``relocalization``: the building, with the robot kidnapped (carried) part way.
- ``board``: chessboard images for intrinsic calibration (no drive).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ceilnav.model.camera import Camera, Mount
from ceilnav.errors import CeilnavError
from ceilnav.model.odometry import OdometryNoise
from ceilnav.infra.parallel import process_map
from ceilnav.sim.kidnap import kidnap
from ceilnav.sim.odometry import simulate_odometry
from ceilnav.sim.scene import CeilingRegion, CeilingScene
from ceilnav.sim.trajectory import DriveBuilder, calibration_bay, lawnmower
from ceilnav.sim.world import jittered_grid

SCENARIOS = ("bay", "building", "multi-height", "relocalization", "board")
CAMERA_Z = 0.3  # optical centre above the floor
CEILING_Z = 2.8


@dataclass
class Scenario:
    """A simulated world and drive with its truth."""

    name: str
    camera: Camera
    scene: CeilingScene | None
    t: np.ndarray  # (N,) frame times, s
    truth: np.ndarray  # (N, 3) true robot poses
    odometry: np.ndarray  # (N, 3) wheel odometry at the frame times
    kidnap_frame: int | None = None
    render: dict | None = None  # options for render_frame


def scenario_camera(mirrored: bool = False) -> Camera:
    """The simulated robot's camera: 640x480, about 70 degrees across, a mild barrel lens."""
    return Camera("LENSMODEL_OPENCV5", [455.0, 455.0, 322.0, 238.5, -0.21, 0.045, 4e-4, -3e-4, 0.0],
                  (640, 480), mirrored=mirrored, mount=Mount(0.12, -0.03, 0.35, CAMERA_Z),
                  h_m=CEILING_Z - CAMERA_Z)


def build_scenario(name: str, seed: int = 0, fps: float = 5.0, mirrored: bool = False) -> Scenario:
    """The named scenario, deterministic from the seed."""
    if name not in SCENARIOS:
        raise CeilnavError(f"unknown scenario {name!r}: expected one of {', '.join(SCENARIOS)}")
    rng = np.random.default_rng(seed)
    cam = scenario_camera(mirrored)
    if name == "board":
        return Scenario(name, cam, None, np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
    if name == "bay":
        xyt = jittered_grid(rng, 4, 3, 1.0, jitter=0.1)
        truth = calibration_bay((1.5, 1.0), fps=fps)
        regions = []
    else:
        xyt = jittered_grid(rng, 8, 6, 1.2, jitter=0.2)
        sweep = lawnmower((0.3, 0.3), (8.4, 6.0), 1.2, fps=fps)
        truth = DriveBuilder(sweep[-1], fps).drive_to(0.3, 6.3).drive_to(0.3, 0.3).build()
        truth = np.concatenate([sweep, truth[1:]])
        regions = []
        if name == "multi-height":  # a bulkhead 30 cm lower and a recess 25 cm higher
            regions = [CeilingRegion(2.9, 1.5, 5.3, 3.3, CEILING_Z - 0.30),
                       CeilingRegion(6.5, 3.9, 9.5, 6.9, CEILING_Z + 0.25)]
    z = np.full(len(xyt), CEILING_Z)
    for r in regions:
        z[r.contains(xyt[:, :2])] = r.z
    scene = CeilingScene.random(rng, xyt, z, arm_length=0.25, arm_width=0.05, regions=regions,
                                base_z=CEILING_Z, n_touching_lights=2, n_touching_cables=1)
    odo = simulate_odometry(truth, rng, OdometryNoise(), scale_error=0.01)
    kidnap_frame = None
    if name == "relocalization":
        kidnap_frame = int(0.55 * len(truth))
        centre = np.array([4.5, 3.3])  # turned round about the centre: the sweep stays inside
        truth = kidnap(truth, kidnap_frame, np.r_[2 * centre - truth[kidnap_frame, :2],
                                                  truth[kidnap_frame, 2] + np.pi])
    t = np.arange(len(truth)) / fps
    return Scenario(name, cam, scene, t, truth, odo, kidnap_frame,
                    dict(blur_px=0.8, noise_sigma=2.0, vignetting=0.2))


# ----------------------------------------------------------------------------------- writing
def write_scenario(scn: Scenario, out, force: bool = False, jobs: int | None = None,
                   progress=None, seed: int = 0) -> Path:
    """Render and write the scenario's drive folder and truth under ``out``; returns ``out``."""
    from ceilnav.formats import (Detections, Map, Poses, write_calib, write_detections,
                                 write_drive, write_map, write_poses)
    from ceilnav.formats.atomic import check_writable

    out = Path(out)
    if scn.name == "board":
        return _write_board(scn, out, force, seed, progress)
    drive, truth_dir = out / "drive", out / "truth"
    for p in (drive / "frames.csv", truth_dir / "map.yaml", truth_dir / "calib.yaml",
              truth_dir / "poses.csv", truth_dir / "detections.csv"):
        check_writable(p, force)
    (drive / "images").mkdir(parents=True, exist_ok=True)
    truth_dir.mkdir(parents=True, exist_ok=True)
    names = [f"images/frame_{i:05d}.png" for i in range(len(scn.t))]
    _render_all(scn, [drive / n for n in names], jobs, progress, seed)
    write_drive(drive, scn.t, names, np.c_[scn.t, scn.odometry], force=force)
    write_map(truth_dir / "map.yaml", Map.from_arrays(scn.scene.crosses, z=scn.scene.z),
              force=force, extra={"notes": f"ceilnav simulator truth, scenario {scn.name}"})
    write_calib(truth_dir / "calib.yaml", scn.camera, force=force,
                notes=f"ceilnav simulator truth, scenario {scn.name}")
    n = len(scn.t)
    write_poses(truth_dir / "poses.csv", Poses(scn.t, scn.truth, ["ok"] * n, np.zeros((n, 3, 3))),
                force=force)
    t, uv, th, ids = _truth_detections(scn)
    write_detections(truth_dir / "detections.csv",
                     Detections(t, uv, th, extra={"id": np.array([f"L{i:04d}" for i in ids])}),
                     force=force)
    return out


def _truth_detections(scn: Scenario):
    from ceilnav.sim.render import frame_truth

    rows = []
    for t, pose in zip(scn.t, scn.truth):
        ids, q, th, whole = frame_truth(scn.camera, pose, scn.scene)
        rows += [(t, q[k], th[k], ids[k]) for k in np.flatnonzero(whole)]
    if not rows:
        return np.zeros(0), np.zeros((0, 2)), np.zeros(0), np.zeros(0, int)
    t, q, th, ids = zip(*rows)
    return np.array(t), np.array(q), np.array(th), np.array(ids)


def _render_chunk(args):
    import cv2

    from ceilnav.formats.atomic import atomic_write_bytes
    from ceilnav.sim.render import render_frame

    cam, scene, poses, paths, options, seed, start = args
    for k, (pose, path) in enumerate(zip(poses, paths)):
        rng = np.random.default_rng([seed, start + k])  # per-frame stream: same at any job count
        img = render_frame(cam, pose, scene, rng, **options)
        ok, buf = cv2.imencode(".png", img)
        atomic_write_bytes(path, buf.tobytes(), force=True)
    return len(paths)


def _render_all(scn: Scenario, paths, jobs, progress, seed):
    size = 20
    chunks = [(scn.camera, scn.scene, scn.truth[i:i + size], paths[i:i + size], scn.render,
               seed, i) for i in range(0, len(paths), size)]
    process_map(_render_chunk, chunks, jobs, progress, weight=lambda c: len(c[3]))


def _write_board(scn: Scenario, out: Path, force: bool, seed: int, progress) -> Path:
    import cv2

    from ceilnav.formats import write_calib
    from ceilnav.formats.atomic import atomic_write_bytes, check_writable
    from ceilnav.sim.board import SimBoard, render_board_set

    truth = out / "truth" / "calib.yaml"
    check_writable(truth, force)
    (out / "images").mkdir(parents=True, exist_ok=True)
    board = SimBoard("chessboard", 9, 6, 0.03)
    images, _, _ = render_board_set(scn.camera, board, 24, seed=seed)
    for i, img in enumerate(images):
        ok, buf = cv2.imencode(".png", img)
        p = out / "images" / f"board_{i:02d}.png"
        if p.exists() and not force:
            check_writable(p, force)
        atomic_write_bytes(p, buf.tobytes(), force=True)
        if progress:
            progress(1)
    write_calib(truth, scn.camera, force=force,
                notes="ceilnav simulator truth: chessboard 9x6 inner corners, 0.03 m squares")
    return out
