"""Draws docs/figures/conventions.png: the frames of docs/conventions.md, from the code's model.

Run: uv run python docs/figures/conventions.py
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ceilnav.model.camera import Camera, Mount  # noqa: E402

POSE = np.array([2.0, 1.0, np.pi / 2])
MARK = np.array([1.5, 1.2, np.radians(10)])
MOUNT = Mount(0.10, 0.0, np.pi / 2)


def arrow(ax, o, d, color, label, **kw):
    ax.annotate("", xy=o + d, xytext=o, arrowprops=dict(arrowstyle="->", color=color, lw=2))
    ax.text(*(o + 1.12 * d), label, color=color, ha="center", va="center", **kw)


def cross(ax, c, theta, size, color):
    for a in (theta, theta + np.pi / 2):
        d = 0.5 * size * np.array([np.cos(a), np.sin(a)])
        ax.plot(*np.c_[c - d, c + d], color=color, lw=4, solid_capstyle="butt")


def main():
    fig, axes = plt.subplots(1, 3, figsize=(15, 5))
    ax = axes[0]
    ax.set_title("World, seen from above (z up, angles CCW)")
    arrow(ax, np.zeros(2), np.array([0.6, 0]), "k", "x")
    arrow(ax, np.zeros(2), np.array([0, 0.6]), "k", "y")
    c, s = np.cos(POSE[2]), np.sin(POSE[2])
    R = np.array([[c, -s], [s, c]])
    arrow(ax, POSE[:2], R @ [0.5, 0], "tab:blue", "robot x\n(forward)")
    arrow(ax, POSE[:2], R @ [0, 0.5], "tab:blue", "robot y\n(left)")
    cam_xy = POSE[:2] + R @ [MOUNT.x, MOUNT.y]
    ax.plot(*cam_xy, "o", color="tab:green")
    ca, sa = np.cos(POSE[2] + MOUNT.theta), np.sin(POSE[2] + MOUNT.theta)
    arrow(ax, cam_xy, 0.35 * np.array([ca, sa]), "tab:green", "+u")
    cross(ax, MARK[:2], MARK[2], 0.2, "tab:red")
    ax.text(MARK[0], MARK[1] + 0.2, "cross (1.5, 1.2, 10 deg)", color="tab:red", ha="center")
    ax.set_xlim(-0.3, 3.0), ax.set_ylim(-0.3, 2.2), ax.set_aspect("equal"), ax.grid(alpha=0.3)
    for ax, mirrored in zip(axes[1:], (False, True)):
        cam = Camera.pinhole(600.0, 320.0, 240.0, (640, 480), mirrored=mirrored, mount=MOUNT,
                             h_m=2.5)
        q, th = cam.project(POSE[None], MARK[None])
        qa, _ = cam.project(np.repeat(POSE[None], 2, 0), np.array([[2.3, 1.0, 0], [2.0, 1.3, 0]]))
        q0, _ = cam.project(POSE[None], np.array([[2.0, 1.0, 0]]))
        ax.set_title(f"The image (u right, v down), mirrored: {str(mirrored).lower()}")
        ax.set_xlim(0, 640), ax.set_ylim(480, 0), ax.set_aspect("equal")
        cross(ax, q[0], th[0], 50, "tab:red")
        ax.text(q[0, 0], q[0, 1] - 40, f"q = ({q[0, 0]:.0f}, {q[0, 1]:.0f}), "
                f"theta_i = {np.degrees(th[0]):.0f} deg", color="tab:red", ha="center")
        for qq, name in zip(qa, ("world +x", "world +y")):  # 0.3 m along each world axis
            arrow(ax, q0[0], qq - q0[0], "k", name)
        ax.plot(*q0[0], "o", color="tab:blue")
        ax.text(q0[0, 0] + 8, q0[0, 1] + 24, "robot origin", color="tab:blue")
    fig.tight_layout()
    out = Path(__file__).with_suffix(".png")
    fig.savefig(out, dpi=80)
    print(out)


if __name__ == "__main__":
    main()
