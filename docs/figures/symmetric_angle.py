"""Draws docs/figures/symmetric_angle.png: the image angle of a cross (docs/formats.md, detections).

The image of a cross is not conformal under lens distortion, unequal fx, fy or tilt: its two arms
are not perpendicular there, so "one arm's angle modulo pi/2" would depend on the arm. The
detections' ``theta`` is the symmetric angle of both arms, the four-fold circular mean
``arg(exp(4i alpha_1) + exp(4i alpha_2)) / 4`` in [0, pi/2), computed here by the model's own
``ceilnav.model.camera.symmetric_arm_angle``. The skew is exaggerated (12 degrees) to be seen.

Run: uv run python docs/figures/symmetric_angle.py
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ceilnav.model.camera import symmetric_arm_angle  # noqa: E402

ALPHA_1 = np.radians(18.0)  # image direction of arm 1: atan2(dv, du)
ALPHA_2 = np.radians(18.0 + 90.0 + 12.0)  # arm 2, 12 degrees off perpendicular


def unit(a):
    return np.array([np.cos(a), np.sin(a)])


def arc(ax, a0, a1, r, color, label, label_r=None):
    t = np.linspace(a0, a1, 40)
    ax.plot(r * np.cos(t), r * np.sin(t), color=color, lw=1.2)
    m = 0.5 * (a0 + a1)
    ax.text(*((label_r or r + 0.12) * unit(m)), label, color=color, ha="center", va="center")


def main():
    theta_i = float(symmetric_arm_angle(unit(ALPHA_1)[None], unit(ALPHA_2)[None])[0])
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 5.2))

    ax.set_title("A cross in the image (u right, v down)")
    for a, name in ((ALPHA_1, "arm 1"), (ALPHA_2, "arm 2")):
        d = unit(a)
        ax.plot(*np.c_[-d, d], color="tab:red", lw=6, solid_capstyle="butt")
        ax.text(*(1.12 * d), name, color="tab:red", ha="center", va="center")
    for a in (theta_i, theta_i + np.pi / 2):  # the perpendicular cross at theta_i
        d = 1.05 * unit(a)
        ax.plot(*np.c_[-d, d], color="k", lw=1, ls="--")
    ax.annotate("", xy=(1.35, 0), xytext=(0, 0), arrowprops=dict(arrowstyle="->", lw=1.5))
    ax.text(1.42, 0, "+u", va="center")
    ax.annotate("", xy=(0, 1.1), xytext=(0, 0), arrowprops=dict(arrowstyle="->", lw=1.5))
    ax.text(0.08, 1.1, "+v", va="center")
    arc(ax, 0, ALPHA_1, 0.5, "tab:red", "alpha_1", 0.68)
    arc(ax, 0, ALPHA_2, 0.32, "tab:red", "alpha_2", 0.45)
    arc(ax, 0, theta_i, 0.85, "k", "theta_i", 1.0)
    ax.text(-1.25, 1.9, f"alpha_1 = {np.degrees(ALPHA_1):.0f} deg, alpha_2 = "
            f"{np.degrees(ALPHA_2):.0f} deg ({np.degrees(ALPHA_2) - 90:.0f} modulo 90)\n"
            f"theta_i = {np.degrees(theta_i):.1f} deg: the dashed perpendicular cross",
            va="bottom")
    ax.set_xlim(-1.3, 1.7), ax.set_ylim(2.0, -1.3), ax.set_aspect("equal"), ax.axis("off")

    bx.set_title("The four-fold circular mean: exp(4i alpha)")
    t = np.linspace(0, 2 * np.pi, 200)
    bx.plot(np.cos(t), np.sin(t), color="0.7")
    z = [np.exp(4j * ALPHA_1), np.exp(4j * ALPHA_2)]
    for zk, name in zip(z, ("exp(4i alpha_1)", "exp(4i alpha_2)")):
        bx.annotate("", xy=(zk.real, zk.imag), xytext=(0, 0),
                    arrowprops=dict(arrowstyle="->", color="tab:red", lw=1.5))
        bx.text(1.18 * zk.real, 1.12 * zk.imag, name, color="tab:red", ha="center")
    s = (z[0] + z[1]) / 2
    bx.annotate("", xy=(s.real, s.imag), xytext=(0, 0), arrowprops=dict(arrowstyle="->", lw=2))
    bx.text(s.real + 0.08, s.imag - 0.1, "their mean:\nits angle is 4 theta_i", va="top")
    bx.text(-1.25, -1.45, "theta_i = arg(exp(4i alpha_1) + exp(4i alpha_2)) / 4, in [0, pi/2)\n"
            "a quarter turn of either arm (4 x 90 deg) leaves it unchanged;\n"
            "for perpendicular arms it is either arm's angle modulo pi/2")
    bx.set_xlim(-1.5, 1.9), bx.set_ylim(-1.7, 1.5), bx.set_aspect("equal"), bx.axis("off")

    fig.tight_layout()
    out = Path(__file__).with_suffix(".png")
    fig.savefig(out, dpi=80)
    print(out)


if __name__ == "__main__":
    main()
