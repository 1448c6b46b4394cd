"""What a run leaves behind: the checks that it can be written, the trajectory plot and the
onboard-camera animation.

The plot and the animation are made from logs (the flight log rows, frames recorded during the
flight), never from live state, so they can be regenerated from a run folder. The output paths are
checked before take-off (:func:`check_output_path`): a flight must not end with nowhere to go.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from gatenav.hal.config_base import ConfigError

from .flightlog import FlightLog

# what write_run puts in a run folder (each must be creatable as a file)
RUN_FILES = ("summary.json", "flightlog.csv", "config.json", "trajectory.png", "onboard.gif")


def check_output_path(option: str, path: str | Path, folder: bool = False) -> None:
    """Raise :class:`ConfigError` (one line naming ``option`` and ``path``) unless ``path`` can be
    written: as a folder (``folder``, created with its parents) or as a file (its missing parent
    folders created). Nothing is left behind: the check writes and removes a probe file in the
    nearest folder that exists, since permission bits alone do not tell (root passes them, yet
    cannot create files in /proc or /sys)."""
    text = str(path)

    def fail(why: str) -> ConfigError:
        return ConfigError(f"{option} {text}: {why}")

    if not text:
        raise fail("empty path")
    p = Path(os.path.abspath(text))
    if p.exists():
        if folder and not p.is_dir():
            raise fail("exists and is not a folder")
        if not folder:
            if p.is_dir():
                raise fail("is a folder, not a file")
            try:  # append mode: opens for writing without touching the contents
                with open(p, "ab"):
                    pass
            except OSError as err:
                raise fail(f"cannot be written ({err.strerror or err})") from None
            return
        for name in RUN_FILES:
            if (p / name).is_dir():
                raise fail(f"{name} in it is a folder")
        probe_in = p
    else:
        probe_in = p.parent
        while not probe_in.exists() and probe_in != probe_in.parent:
            probe_in = probe_in.parent
        if not probe_in.is_dir():
            raise fail(f"{probe_in} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".gatenav-write-check-", dir=probe_in)
    except OSError as err:
        raise fail(f"cannot create files in {probe_in} ({err.strerror or err})") from None
    os.close(fd)
    os.unlink(probe)


def plot_trajectory(log: FlightLog, path: str | Path, gates: list[dict] | None = None, room: dict | None = None,
                    title: str = "") -> Path:
    """Top (x-y) and side (x-z) views of the true path (the estimate dashed), with the gates, as the
    paper's Fig. 4."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    true = np.stack([log.column(c) for c in ("true_x", "true_y", "true_z")], axis=1)
    est = np.stack([log.column(c) for c in ("est_x", "est_y", "est_z")], axis=1)
    fig, (top, side) = plt.subplots(2, 1, figsize=(8, 7), gridspec_kw={"height_ratios": [1.6, 1]})
    for ax, (i, j), lab in ((top, (0, 1), "y [m]"), (side, (0, 2), "z [m]")):
        if np.isfinite(true).all():
            ax.plot(true[:, i], true[:, j], lw=1.2, label="true")
        ax.plot(est[:, i], est[:, j], "--", lw=0.8, alpha=0.8, label="estimate")
        ax.set_xlabel("x [m]")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    for g in gates or []:
        c, n = np.array(g["centre"]), np.array(g["normal"])
        w, h = g["opening_m"]
        r = np.cross(n, [0.0, 0.0, 1.0])
        a, b = c - r * w / 2, c + r * w / 2
        top.plot([a[0], b[0]], [a[1], b[1]], color="orange", lw=4)
        top.annotate(g["name"], (c[0], c[1]), textcoords="offset points", xytext=(4, 8), fontsize=8)
        top.arrow(c[0], c[1], 0.3 * n[0], 0.3 * n[1], head_width=0.06, color="orange")
        side.plot([c[0], c[0]], [c[2] - h / 2, c[2] + h / 2], color="orange", lw=4)
    if room:
        lo, hi = room["min"], room["max"]
        top.set_xlim(lo[0], hi[0])
        top.set_ylim(lo[1], hi[1])
        side.set_xlim(lo[0], hi[0])
        side.set_ylim(0, hi[2])
    top.set_aspect("equal")
    top.legend(loc="upper right", fontsize=8)
    if title:
        top.set_title(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_camera_gif(frames: list[tuple], path: str | Path, fps: float = 5.0, scale: int = 2) -> Path:
    """An animated GIF of (grey image, predicted corners (4, 2) or None, visible (4,) or None[, truth]) with
    the predicted corners drawn as dots (TL red, BL green, BR blue, TR yellow; hollow when reported not
    visible) and, where ``truth`` = (corners (4, 2), in-image (4,)) is given, the true ones as white
    crosses. Predictions lag the image by the detection latency (~50 ms)."""
    from PIL import Image, ImageDraw

    colours = [(255, 60, 60), (60, 220, 60), (80, 120, 255), (255, 220, 0)]
    images = []
    for item in frames:
        img, corners, visible = item[:3]
        truth = item[3] if len(item) > 3 else None
        # 16 grey levels: the sensor noise (a few DN) would otherwise defeat GIF's compression (~4x bigger)
        im = Image.fromarray((img // 16) * 16 + 8).convert("RGB").resize((img.shape[1] * scale, img.shape[0] * scale), Image.NEAREST)
        if corners is not None:
            d = ImageDraw.Draw(im)
            pts = [((u + 0.5) * scale, (v + 0.5) * scale) for u, v in corners]
            vis = visible if visible is not None else [True] * 4
            if all(vis):
                d.line(pts + [pts[0]], fill=(255, 255, 255), width=1)
            for (x, y), col, v in zip(pts, colours, vis):
                r = 3 * scale
                d.ellipse([x - r, y - r, x + r, y + r], outline=col, fill=col if v else None, width=2)
        if truth is not None:
            d = ImageDraw.Draw(im)
            for (u, v), inside in zip(*truth):
                if inside:
                    x, y = (u + 0.5) * scale, (v + 0.5) * scale
                    d.line([x - 5, y, x + 5, y], fill=(255, 255, 255), width=1)
                    d.line([x, y - 5, x, y + 5], fill=(255, 255, 255), width=1)
        images.append(im.convert("P", palette=Image.ADAPTIVE, colors=32))
    path = Path(path)
    if images:
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0, optimize=True)
    return path
