"""docs/python-api.md is an example that is also a test: its python blocks run, in order, in one
namespace, inside a demo output folder, and what they compute is checked against the truth."""

import pytest
import os
import re
from pathlib import Path

import numpy as np

from ceilnav.formats import read_poses

DOC = Path(__file__).resolve().parents[1] / "docs" / "python-api.md"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


@pytest.mark.slow
def test_every_python_block_of_the_api_page_runs_and_gives_the_truth(demo_run, capsys):
    out, _ = demo_run
    blocks = python_blocks(DOC.read_text())
    assert len(blocks) >= 5
    cwd = os.getcwd()
    os.chdir(out.parent)
    (out.parent / "demo-out").unlink(missing_ok=True)
    (out.parent / "demo-out").symlink_to(out, target_is_directory=True)
    ns: dict = {}
    try:
        for i, block in enumerate(blocks):
            exec(compile(block, f"{DOC.name} block {i + 1}", "exec"), ns)
    finally:
        os.chdir(cwd)
    printed = capsys.readouterr().out
    # 2: the localizer tracks the demo's run drive: nearly every frame ok
    assert ns["statuses"].count("ok") > 0.9 * len(ns["statuses"]), printed
    # 3: unproject inverts project: the ray meets the ceiling at the cross, in the robot frame
    rays, cam, near, cross = ns["rays"], ns["camera"], ns["near"], ns["cross"]
    xy_robot = cam.ceiling_points(rays, np.array([cam.h_m]))[0]
    c, s = np.cos(near[2]), np.sin(near[2])
    expect = np.array([[c, s], [-s, c]]) @ (cross[:2] - near[:2])
    assert np.allclose(xy_robot, expect, atol=1e-9)
    # 4: global localization from one frame, with no prior, agrees with the tracking
    # localizer's pose of that frame (the demo's poses.csv, within millimetres of the truth)
    res, k = ns["res"], ns["k"]
    tracked = read_poses(out / "poses.csv")
    assert res.status == "ok" and tracked.status[k] == "ok"
    assert np.hypot(*(res.best.pose[:2] - tracked.xyt[k, :2])) < 0.01
    assert abs(np.angle(np.exp(1j * (res.best.pose[2] - tracked.xyt[k, 2])))) < np.radians(0.2)
    # 5: the detector finds the rendered crosses that are fully in view, within 0.5 px
    frame, found = ns["frame"], ns["found"]
    q = frame.q_px[frame.fully_visible]
    d = np.min(np.linalg.norm(found.uv[:, None] - q[None], axis=2), axis=0)
    assert len(q) >= 3 and np.all(d < 0.5), d
