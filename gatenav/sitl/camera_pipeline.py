"""Frames on the simulated clock: capture at the camera rate, deliver after the latency.

At each capture time the camera pose is sent to a renderer: worker
processes (``render_workers`` > 0, round-robin, so rendering overlaps with
the physics on other cores) or a render-only PyBullet client in this process
(the drone's own body is not in it, so the camera never sees the inside of
its own frame). A frame becomes visible to the flight side ``latency_s``
after capture; only then does the loop wait for it. Noise is added here, in
capture order, with this pipeline's rng: the frames are bit-identical
whichever renderer drew them and however long it took.
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np
import pybullet as p

from gatenav.config import CameraConfig
from gatenav.hal.types import Frame

from .camera import HimaxCamera
from .world import WorldSpec, build_world


class CameraPipeline:
    def __init__(self, cfg: CameraConfig, rng: np.random.Generator, world_spec: WorldSpec) -> None:
        self.cfg = cfg
        self.camera = HimaxCamera(cfg, rng, world_spec)
        self.intrinsics = self.camera.intrinsics
        self.period = 1.0 / cfg.rate_hz
        self.next_capture = 0.0
        self.seq = 0
        self._latest: Frame | None = None
        self._in_flight: deque = deque()
        self._workers = [self.camera.make_worker() for _ in range(cfg.render_workers)]
        self._client = None
        if not self._workers:
            self._client = p.connect(p.DIRECT)
            build_world(self._client, world_spec)
        self.frames = 0
        self.render_s = 0.0  # in-process render time
        self.wait_s = 0.0  # time the loop spent waiting for a worker's frame

    def on_tick(self, t: float, pos, quat, vel, omega_world) -> None:
        q = self._in_flight
        while q and q[0][1] <= t + 1e-12:
            self._deliver(q.popleft())
        if t + 1e-12 >= self.next_capture:
            self.next_capture += self.period
            seq = self.seq
            self.seq += 1
            R = p.getMatrixFromQuaternion(quat)
            w_body = tuple(R[i] * omega_world[0] + R[i + 3] * omega_world[1] + R[i + 6] * omega_world[2] for i in range(3))
            if self._workers:
                self._workers[seq % len(self._workers)].submit(seq, pos, quat)
                payload = None
            else:
                w0 = time.perf_counter()
                payload = self.camera.render_raw(self._client, pos, quat)
                self.render_s += time.perf_counter() - w0
            q.append((seq, t + self.cfg.latency_s, t, quat, vel, w_body, payload))

    def _deliver(self, item) -> None:
        seq, _due, t_capture, quat, vel, w_body, raw = item
        if raw is None:
            w0 = time.perf_counter()
            raw = self._workers[seq % len(self._workers)].collect(seq)
            self.wait_s += time.perf_counter() - w0
        img = self.camera.postprocess(raw, quat, vel, w_body)
        self._latest = Frame(img, t_capture, self.intrinsics, seq)
        self.frames += 1

    def latest(self) -> Frame | None:
        return self._latest

    def report(self) -> dict:
        return {
            "frames": self.frames,
            "resolution": [self.intrinsics.width, self.intrinsics.height],
            "render_workers": len(self._workers),
            "render_ms_per_frame": round(1e3 * self.render_s / self.frames, 2) if self.frames and not self._workers else None,
            "wait_ms_per_frame": round(1e3 * self.wait_s / self.frames, 2) if self.frames and self._workers else None,
        }

    def close(self) -> None:
        for w in self._workers:
            w.close()
        self._workers = []
        if self._client is not None:
            try:
                p.disconnect(physicsClientId=self._client)
            except p.error:
                pass
            self._client = None
