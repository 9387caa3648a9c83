"""Draws docs/figures/mcap-output.png: what `localize --mcap` writes for the demo's run drive,
decoded with the mcap reader and its ROS 2 decoder and drawn with matplotlib (a stand-in for a
viewer: it is not a Foxglove screenshot).

Run: uv run python docs/figures/mcap_output.py [DEMO_OUT]   (without DEMO_OUT it runs the demo,
seed 1, in a temporary folder first)
"""

import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402

from ceilnav.formats import read_calib, read_detections, read_map, read_poses  # noqa: E402
from ceilnav.interop.mcap_out import write_results_mcap  # noqa: E402

OUT = Path(__file__).with_name("mcap-output.png")


def decoded(path):
    """topic -> [decoded message], in log-time order."""
    out = {}
    with open(path, "rb") as f:
        for _, ch, _, m in make_reader(f, decoder_factories=[DecoderFactory()]) \
                .iter_decoded_messages(log_time_order=True):
            out.setdefault(ch.topic, []).append(m)
    return out


def xy(points):
    return np.array([[p.x, p.y] for p in points]).reshape(-1, 2)


def draw_lines(ax, mk, **kw):
    """A LINE_LIST (pairs) or LINE_STRIP marker, in its own frame (points as they are)."""
    p = xy(mk.points)
    if mk.type == 5:
        for a, b in p.reshape(-1, 2, 2):
            ax.plot(*np.c_[a, b], **kw)
    else:
        ax.plot(*p.T, **kw)


def to_map(tf, p):
    """Points (K, 2) of base_link into map, by a decoded TransformStamped."""
    t, q = tf.transform.translation, tf.transform.rotation
    th = 2 * np.arctan2(q.z, q.w)
    c, s = np.cos(th), np.sin(th)
    return p @ np.array([[c, s], [-s, c]]) + [t.x, t.y]


def main(demo_out=None):
    if demo_out is None:
        from cli.demo import run_demo

        demo_out = Path(tempfile.mkdtemp()) / "demo-out"
        run_demo(demo_out, seed=1)
    demo_out = Path(demo_out)
    mcap = Path(tempfile.mkdtemp()) / "run.mcap"
    write_results_mcap(mcap, read_map(demo_out / "map.yaml"), read_poses(demo_out / "poses.csv"),
                       read_detections(demo_out / "run-drive" / "detections.csv"),
                       read_calib(demo_out / "calib.yaml").camera)
    msgs = decoded(mcap)
    markers = msgs["/ceilnav/map"][0].markers
    pose = np.array([[m.pose.pose.position.x, m.pose.pose.position.y]
                     for m in msgs["/ceilnav/pose"]])
    # one frame with detections, and its transform
    stamps = {(m.transforms[0].header.stamp.sec, m.transforms[0].header.stamp.nanosec):
              m.transforms[0] for m in msgs["/tf"]}
    k = len(msgs["/ceilnav/detections"]) // 3
    while True:
        det = msgs["/ceilnav/detections"][k].markers[0]
        key = (det.header.stamp.sec, det.header.stamp.nanosec)
        if det.action == 0 and key in stamps and len(det.points) >= 12:
            break
        k += 1
    tf = stamps[key]

    fig, axes = plt.subplots(1, 2, figsize=(14, 6.6), gridspec_kw={"width_ratios": [1.5, 1]})
    fig.suptitle("ceilnav MCAP output (localize --mcap, demo run drive), decoded with mcap + "
                 "mcap_ros2 and drawn with matplotlib: not a Foxglove screenshot", fontsize=10)
    ax = axes[0]
    ax.set_title("/ceilnav/map (crosses, ids), /ceilnav/pose (path), /ceilnav/detections of "
                 "one frame via /tf", fontsize=9)
    for mk in markers:
        if mk.ns == "crosses":
            draw_lines(ax, mk, color="tab:orange", lw=1.5)
        elif mk.ns == "ids":
            ax.text(mk.pose.position.x, mk.pose.position.y, mk.text, fontsize=5, color="0.3")
    ax.plot(*pose.T, color="tab:blue", lw=0.8, label="/ceilnav/pose")
    p_map = to_map(tf, xy(det.points))
    for a, b in p_map.reshape(-1, 2, 2):
        ax.plot(*np.c_[a, b], color="tab:green", lw=1.5)
    ax.plot([], [], color="tab:green", label="detections (base_link -> map by /tf)")
    ax.plot(tf.transform.translation.x, tf.transform.translation.y, "o", color="tab:green")
    ax.set_aspect("equal")
    ax.set_xlabel("map x (m)")
    ax.set_ylabel("map y (m)")
    ax.legend(loc="upper right", fontsize=8)

    ax = axes[1]
    centre = p_map.reshape(-1, 4, 2)[0].mean(0)  # around the frame's first detection
    crosses = {mk.id: mk for mk in markers if mk.ns == "crosses"}
    j = min(crosses, key=lambda i: np.hypot(*(xy(crosses[i].points).mean(0) - centre)))
    c0 = xy(crosses[j].points).mean(0)
    name = next(mk.text for mk in markers if mk.ns == "ids" and mk.id == j)
    ax.set_title(f"cross {name}: its 1-sigma ellipse (LINE_STRIP), true scale",
                 fontsize=9)
    ring = None
    for mk in markers:
        if mk.id == j and mk.ns == "ellipses":
            ring = (xy(mk.points) - c0) * 1000  # mm
            ax.plot(*ring.T, color="tab:purple", lw=1.5, label="1-sigma ellipse")
    arms = (xy(crosses[j].points) - c0) * 1000
    for a, b in arms.reshape(-1, 2, 2):
        ax.plot(*np.c_[a, b], color="tab:orange", lw=2)
    ax.plot([], [], color="tab:orange", lw=2, label="cross arms (run off the panel)")
    r = 2.5 * np.abs(ring).max() if ring is not None else 5.0
    ax.set_xlim(-r, r)
    ax.set_ylim(-r, r)
    ax.set_aspect("equal")
    ax.set_xlabel("x - centre (mm)")
    ax.set_ylabel("y - centre (mm)")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)
    print(f"{OUT} ({len(markers)} map markers, {len(pose)} poses, frame {k}: "
          f"{len(det.points) // 4} detections)")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else None)
