"""Frames on the simulated clock: capture at the camera rate, deliver after the latency.

At each capture time the frame is cut into ``render_workers + 1``
horizontal bands: this process draws the first with a renderer of its own
(``registry.make_renderer``; for "tiny" a render-only PyBullet client: the
drone's own body is not in it, so the camera never sees the inside of its
own frame) while worker processes draw the others with theirs,
so the frame's wall time is divided among the cores (equal bands: giving
this process, which also runs the loop, a shorter one made no difference
beyond the benchmark's noise). A frame becomes visible to the flight side ``latency_s``
after capture; only then does the loop wait for it. Noise is added here, in
capture order, with this pipeline's rng: the frames are bit-identical
whichever renderer drew them and however long it took (the bands of a
split frame match the whole frame to a pixel in ~25,000; see
``bands.band_intrinsics``).

Why bands and not whole frames round-robin: a frame is due ``latency_s``
(20 ms) of simulated time after its capture, which at 25x real time is under
a millisecond of wall time, so a frame cannot be drawn ahead of need and a
second worker rendering the *next* frame would sit idle.

With ``aideck_worker`` one process (``aideck.AideckWorker``, the simulated AI-deck) draws each whole
frame, post-processes it with this pipeline's rng stream and runs the GAP8's network on it: this
process submits at capture, delivers the frame at capture + ``latency_s`` with its pixels collected when
first read (``DeferredFrame``), and takes the estimate when the simulated GAP8 asks ``estimate(seq)`` for
it, so the loop draws nothing itself and waits only for what it uses.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np
import pybullet as p

from gatenav.hal.geometry import to_body
from gatenav.hal.types import Frame, Pose
from gatenav.sitl.sensors.config import CameraConfig, aideck_worker_on
from gatenav.sitl.world import WorldSpec

from .bands import band_intrinsics, split_rows
from .himax import HimaxCamera
from .registry import DEFAULT_RENDERER

_IN_AIDECK = "aideck"  # an in-flight frame's image: with the AI-deck worker, to be collected from it


class DeferredFrame(Frame):
    """A frame from the AI-deck worker whose pixels are collected the first time ``image`` is read.

    Why: with the worker running the network, nothing in the loop looks at the pixels (the simulated GAP8
    takes the worker's estimate at capture + latency + inference), so waiting for them at capture +
    ``latency_s`` (20 ms of simulated time: ~3 ms of wall time at 7x) made the loop wait for the worker's
    render and post-processing ~0.9 ms a frame. A reader (the HAL camera, the GIF, the Wi-Fi stream, a
    detector run here) gets the same pixels, then; the pipeline collects a frame's pixels at the latest when
    the next frame arrives, by which time the worker has sent them. The flight is the same bytes."""

    __slots__ = ("_fetch", "_pixels")

    def __init__(self, image, timestamp: float, intrinsics, seq: int = 0, capture_pose: Pose | None = None, *,
                 fetch=None) -> None:
        """``Frame``'s fields (so ``dataclasses.replace`` works), or ``image=None`` and ``fetch(seq)``."""
        if image is None and fetch is None:
            raise ValueError("DeferredFrame needs its image or a fetch")
        set_ = object.__setattr__  # frozen; and the dataclass's own __init__ would set the ``image`` property
        set_(self, "_fetch", None if image is not None else fetch)
        set_(self, "_pixels", image)
        set_(self, "timestamp", timestamp)
        set_(self, "intrinsics", intrinsics)
        set_(self, "seq", seq)
        set_(self, "capture_pose", capture_pose)

    def __reduce__(self):  # pickled as the plain frame it is
        return (Frame, (self.image, self.timestamp, self.intrinsics, self.seq, self.capture_pose))

    def pixels(self) -> np.ndarray:
        px = self._pixels
        if px is None:
            px = self._fetch(self.seq)
            object.__setattr__(self, "_pixels", px)
            object.__setattr__(self, "_fetch", None)
        return px

    @property
    def image(self) -> np.ndarray:  # type: ignore[override]
        return self.pixels()


class CameraPipeline:
    """The camera's frames for the simulator's loop: ``on_tick`` captures, ``latest`` is what has arrived."""

    def __init__(self, cfg: CameraConfig, rng: np.random.Generator, world_spec: WorldSpec,
                 renderer: str = DEFAULT_RENDERER, network: tuple | None = None) -> None:
        """``network``: ``build_detector``'s ``(name, weights, precision, runtime[, exact_int8])`` for the AI-deck worker
        to run on every frame (``cfg.aideck_worker`` only; None: frames only)."""
        self.cfg = cfg
        self.camera = HimaxCamera(cfg, rng, world_spec, renderer=renderer)
        self.intrinsics = self.camera.intrinsics
        self.period = 1.0 / cfg.rate_hz
        self.next_capture = 0.0
        self.next_event = 0.0  # the next capture or delivery: ``on_tick`` before it does nothing
        self.seq = 0
        self._latest: Frame | None = None
        self.latest_pose: tuple | None = None
        self._in_flight: deque = deque()
        # band 0 is drawn here, bands 1.. by the workers (render_workers: 0 draws the whole frame here)
        self._render = cfg.render
        # the simulated AI-deck in one process: whole frames, noise and the network there (render_workers unused)
        self._aideck = None
        self.worker_s = np.zeros(3)  # the AI-deck worker's host time: render, post-process, network
        self.estimates = 0  # network outputs taken from the AI-deck worker
        # every Nth frame's network here (main_network_every), by a detector built as the worker builds its own
        self._network_args = network
        self._here_every = 0
        self._here_detector = None
        self.here_estimates = 0  # network outputs computed in this process
        self.here_network_s = 0.0
        if cfg.render and aideck_worker_on(cfg):
            from .aideck import AideckWorker

            self._aideck = AideckWorker(self.camera, network)
            if network is not None:
                self._here_every = cfg.main_network_every
        bands = (split_rows(self.intrinsics.height, cfg.render_workers + 1) if cfg.render and self._aideck is None
                 else [(0, self.intrinsics.height)])
        self._bands = bands
        self._local_intr = band_intrinsics(self.intrinsics, bands[0]) if len(bands) > 1 else self.intrinsics
        self._workers = [self.camera.make_worker(rows=rows) for rows in bands[1:]]
        self._renderer = self.camera.make_renderer() if cfg.render and self._aideck is None else None
        self._blank = np.zeros((self.intrinsics.height, self.intrinsics.width), dtype=np.uint8)
        self.frames = 0
        self.render_s = 0.0  # time this process spent drawing its band
        self.wait_s = 0.0  # time the loop spent waiting for the workers' bands (the AI-deck's frames and estimates)
        self.post_s = 0.0  # blur, vignetting, noise

    def on_tick(self, t: float, pos, quat, vel, omega_world, gate_poses=None) -> None:
        """``gate_poses``: the moving gates now ({name: (x, y, yaw, z)}, ``WorldMotion.current``; None in a
        static world): a frame captured this tick draws them there, in this process and the workers.
        Nothing happens while ``t`` is before ``next_event`` (the simulator does not call it then)."""
        self._on_tick(t, pos, quat, vel, omega_world, gate_poses)
        q = self._in_flight
        self.next_event = min(self.next_capture, q[0][1]) if q else self.next_capture

    def _on_tick(self, t: float, pos, quat, vel, omega_world, gate_poses) -> None:
        q = self._in_flight
        while q and q[0][1] <= t + 1e-12:
            self._deliver(q.popleft())
        if t + 1e-12 >= self.next_capture:
            self.next_capture += self.period
            seq = self.seq
            self.seq += 1
            # PyBullet's matrix, not hal.geometry's: the blur vector, so the frame's bytes, follow its last bits
            w_body = to_body(p.getMatrixFromQuaternion(quat), omega_world)
            if not self._render:
                q.append((seq, t + self.cfg.latency_s, t, tuple(pos), quat, vel, w_body, None))
                return
            if self._aideck is not None:
                self._aideck.submit(seq, t, pos, quat, vel, w_body, gate_poses, network=not self._network_here(seq))
                q.append((seq, t + self.cfg.latency_s, t, tuple(pos), quat, vel, w_body, _IN_AIDECK))
                return
            for w in self._workers:  # first, so they draw while this process does
                w.submit(seq, pos, quat, gate_poses)
            w0 = time.perf_counter()
            if gate_poses:
                self._renderer.set_gate_poses(gate_poses)
            cam_pos, r = self.camera.pose(pos, quat)
            band = self._renderer.render(self._local_intr, cam_pos, r)
            self.render_s += time.perf_counter() - w0
            q.append((seq, t + self.cfg.latency_s, t, tuple(pos), quat, vel, w_body, band))

    def _deliver(self, item) -> None:
        seq, _due, t_capture, pos, quat, vel, w_body, raw = item
        if raw is None:
            self._latest = Frame(self._blank, t_capture, self.intrinsics, seq, Pose(pos, quat))
            self.latest_pose = (pos, quat)
            self.frames += 1
            return
        if raw is _IN_AIDECK:
            prev = self._latest
            if isinstance(prev, DeferredFrame):
                prev.pixels()  # sent long ago (before the estimate the GAP8 took): a frame once gone keeps its image
            self._latest = DeferredFrame(None, t_capture, self.intrinsics, seq, Pose(pos, quat), fetch=self._collect_image)
            self.latest_pose = (pos, quat)
            self.frames += 1
            return
        if self._workers:
            w0 = time.perf_counter()
            raw = np.vstack([raw] + [w.collect(seq) for w in self._workers])
            self.wait_s += time.perf_counter() - w0
        w0 = time.perf_counter()
        img = self.camera.postprocess(raw, quat, vel, w_body)
        self.post_s += time.perf_counter() - w0
        self._latest = Frame(img, t_capture, self.intrinsics, seq, Pose(pos, quat))
        self.latest_pose = (pos, quat)  # the body pose at capture: ground truth, for the oracle and judges
        self.frames += 1

    def _collect_image(self, seq: int) -> np.ndarray:
        w0 = time.perf_counter()
        img, host_s = self._aideck.collect(seq)
        self.wait_s += time.perf_counter() - w0
        self.worker_s[:2] += host_s
        return img

    def latest(self) -> Frame | None:
        return self._latest

    @property
    def runs_network(self) -> bool:
        """Whether the AI-deck worker runs a network on the frames (``network_detector``)."""
        return self._aideck is not None and self._aideck.network_args is not None

    def _network_here(self, seq: int) -> bool:
        """Whether frame ``seq``'s network runs in this process (every ``main_network_every``-th frame)."""
        n = self._here_every
        return n > 0 and seq % n == n - 1

    def network_detector(self):
        """The worker's network as a ``GateDetector`` for the simulated GAP8 (``aideck.WorkerNetwork``):
        waits for the worker to start (building this process's copy of the network meanwhile, where
        ``main_network_every`` gives it frames); a ConfigError if either could not build the network."""
        from .aideck import WorkerNetwork

        try:
            if self._here_every:
                self._network_in_here()
            self._aideck.wait_ready()
            d = self._here_detector
            if d is not None and (d.name, int(d.model_id), tuple(d.image_size)) != (
                    self._aideck.network[0], self._aideck.network[1], tuple(self._aideck.network[2])):
                raise RuntimeError(f"the AI-deck worker's network {self._aideck.network} is not this process's "
                                   f"{(d.name, d.model_id, d.image_size)}")
        except BaseException:
            self.close()  # nothing left running behind the error
            raise
        return WorkerNetwork(self._aideck.network, self.estimate)

    def _network_in_here(self):
        """This process's copy of the worker's network (built once, with the worker's arguments)."""
        if self._here_detector is None:
            from .aideck import build_network

            self._here_detector = build_network(self._network_args)
        return self._here_detector

    def estimate(self, frame: Frame):
        """The network's output for ``frame``: the AI-deck worker's (waits for it if the worker is late),
        or, for the frames ``main_network_every`` gives this process, this process's network on the image
        the worker sent (waiting for that image if need be)."""
        seq = frame.seq
        if self._network_here(seq):
            frame.image  # collected from the worker (counted as waiting) before the network's clock starts
            w0 = time.perf_counter()
            est = self._network_in_here().detect(frame)
            self.here_network_s += time.perf_counter() - w0
            self.here_estimates += 1
            return est
        w0 = time.perf_counter()
        est, host_s = self._aideck.collect_estimate(seq)
        self.wait_s += time.perf_counter() - w0
        self.worker_s[2] += host_s
        self.estimates += 1
        return est

    def report(self) -> dict:
        return {
            "frames": self.frames,
            "resolution": [self.intrinsics.width, self.intrinsics.height],
            "rendered": self._render,
            "render_workers": len(self._workers),
            "aideck_worker": self._aideck is not None,
            "bands": [list(b) for b in self._bands],
            "render_ms_per_frame": round(1e3 * self.render_s / self.frames, 2) if self.frames else None,
            "wait_ms_per_frame": (round(1e3 * self.wait_s / self.frames, 2)
                                  if self.frames and (self._workers or self._aideck) else None),
            "postprocess_ms_per_frame": round(1e3 * self.post_s / self.frames, 2) if self.frames and self._render else None,
            **({} if self._aideck is None or not self.frames else {  # host time in the worker, per frame
                "worker_ms_per_frame": {"render": round(1e3 * float(self.worker_s[0]) / self.frames, 2),
                                        "postprocess": round(1e3 * float(self.worker_s[1]) / self.frames, 2),
                                        "network": (round(1e3 * float(self.worker_s[2]) / self.estimates, 2)
                                                    if self.estimates else None)},
                # whose network ran on the frames the GAP8 took (main_network_every)
                "network_split": {"main_network_every": self._here_every, "in_worker": self.estimates,
                                  "here": self.here_estimates,
                                  "here_ms_per_frame": (round(1e3 * self.here_network_s / self.here_estimates, 2)
                                                        if self.here_estimates else None)},
            }),
        }

    def close(self) -> None:
        if self._aideck is not None:
            if isinstance(self._latest, DeferredFrame):
                try:  # the last frame keeps its pixels for whoever holds it
                    self._latest.pixels()
                except Exception:
                    pass  # the worker died: reading it raises that, as before
            self._aideck.close()
            self._aideck = None
        for w in self._workers:
            w.close()
        self._workers = []
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
