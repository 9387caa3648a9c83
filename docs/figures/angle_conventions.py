"""Draw docs/figures/angle-conventions.png: the symmetric and the one-arm image angle of a cross.

Run: uv run python docs/figures/angle_conventions.py

A cross near the edge of the simulated camera's image (ceilnav.sim.scenarios.scenario_camera,
a barrel lens), drawn by the measurement model (``Camera.project`` and ``project_one_arm``): its
two arms are not perpendicular in the image; the one-arm angle follows one of them, the
symmetric angle (ceilnav's) runs between the two.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ceilnav.sim.scenarios import scenario_camera  # noqa: E402

OUT = Path(__file__).with_name("angle-conventions.png")


def main():
    cam = scenario_camera()
    pose = np.zeros(3)
    centre = np.array([1.45, 0.95, np.radians(20.0)])  # near the image edge
    depth = cam.h_m
    q, sym = cam.project(pose[None], centre[None])
    _, one = cam.project_one_arm(pose[None], centre[None])
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(9, 4.2))
    w, h = cam.image_size
    # the cross's arms, traced on the ceiling and projected
    s = np.linspace(-0.25, 0.25, 41)
    for ax in (ax0, ax1):
        for k in range(2):
            a = centre[2] + k * np.pi / 2
            pts = np.c_[centre[0] + s * np.cos(a), centre[1] + s * np.sin(a), np.zeros_like(s)]
            qq, _ = cam.project(pose[None], pts, np.full(len(s), depth))
            ax.plot(qq[:, 0], qq[:, 1], "k-", lw=3 if ax is ax1 else 1.5)
    ax0.add_patch(plt.Rectangle((0, 0), w, h, fill=False))
    ax0.plot(q[0, 0], q[0, 1], "r+")
    ax0.set_xlim(-20, w + 20)
    ax0.set_ylim(h + 20, -20)
    ax0.set_aspect("equal")
    ax0.set_title("the cross in the image (u right, v down)")
    L = 60.0
    for ang, style, label in ((sym[0], "b-", f"symmetric {np.degrees(sym[0]):.1f} deg"),
                              (one[0], "r--", f"one-arm {np.degrees(one[0]):.1f} deg")):
        for k in range(4):
            a = ang + k * np.pi / 2
            ax1.plot([q[0, 0], q[0, 0] + L * np.cos(a)], [q[0, 1], q[0, 1] + L * np.sin(a)],
                     style, lw=1.2, label=label if k == 0 else None)
    ax1.set_xlim(q[0, 0] - 70, q[0, 0] + 70)
    ax1.set_ylim(q[0, 1] + 70, q[0, 1] - 70)
    ax1.set_aspect("equal")
    ax1.legend(loc="lower left", fontsize=8)
    ax1.set_title("close up: the arms are not perpendicular")
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)
    print(f"wrote {OUT}: symmetric {np.degrees(sym[0]):.2f} deg, one-arm {np.degrees(one[0]):.2f}")


if __name__ == "__main__":
    main()
