"""The render worker: raw frames drawn in a second process, so rendering overlaps with physics.

``RenderWorker`` starts a "spawn" process that makes its own renderer (``registry.make_renderer``:
for "tiny", its own PyBullet DIRECT client with the same world) and returns raw greyscale images,
bit-identical to the same renderer in-process. A worker can render one horizontal band of the
image (``bands.band_intrinsics``), so that several share a frame.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
import traceback
from dataclasses import astuple

import numpy as np

from gatenav.sitl.sensors.config import CameraConfig
from gatenav.sitl.world import WorldSpec

from .bands import band_intrinsics
from .model import camera_intrinsics, camera_pose
from .registry import DEFAULT_RENDERER, make_renderer
from .renderer import Lighting, world_lighting

WORKER_TIMEOUT_S = 30.0  # collect() gives up after this long (covers the worker's start-up)


def _worker_main(conn, cfg_data: dict, spec_data: dict, lighting: tuple, rows, renderer_name: str) -> None:
    """Body of the render process: its own renderer of the same world, render on request."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle; it closes us
    parent = os.getppid()
    renderer = None
    try:
        cfg = CameraConfig.model_validate(cfg_data)
        spec = WorldSpec.model_validate(spec_data)
        renderer = make_renderer(renderer_name, spec, shadows=cfg.shadows, lighting=Lighting(*lighting))
        intr = camera_intrinsics(cfg)
        if rows is not None:
            intr = band_intrinsics(intr, rows)
    except BaseException:
        conn.send(("fatal", -1, traceback.format_exc()))
        return
    conn.send(("ready", os.getpid(), None))
    try:
        while True:
            if not conn.poll(1.0):
                if os.getppid() != parent:  # orphaned: the parent died without closing us
                    break
                continue
            msg = conn.recv()
            if msg is None:
                break
            seq, pos, quat, gate_poses = msg
            try:
                if gate_poses:
                    renderer.set_gate_poses(gate_poses)
                cam_pos, r = camera_pose(cfg, pos, quat)
                conn.send(("frame", seq, renderer.render(intr, cam_pos, r)))
            except Exception:
                conn.send(("error", seq, traceback.format_exc()))
    except (EOFError, OSError, BrokenPipeError):
        pass  # the parent went away
    finally:
        try:
            renderer.close()
        except Exception:
            pass


class RenderWorker:
    """Renders raw greyscale frames in a second process ("spawn" context).

    ``submit(seq, body_pos, body_quat, gate_poses=None)`` returns at once; ``collect(seq)``
    blocks until that frame is back and returns it (H, W) uint8, before noise:
    post-process in the caller with its own rng (``HimaxCamera.postprocess``).
    Frames may be submitted ahead and collected in any order. If the worker
    dies or stalls, ``collect`` raises RuntimeError (after at most
    ``timeout_s``). ``close()`` is idempotent; also a context manager.

    ``rows = (r0, r1)`` makes it render only that band of the image
    (``band_intrinsics``): several workers can then share one frame.
    ``renderer`` names the renderer the worker makes (``registry``) for its own copy of the world.

    Requests and results travel over one ``multiprocessing.Pipe``, sent from
    the calling thread: a ``multiprocessing.Queue`` hands them to a feeder
    thread, which waits for the GIL while the simulation loop holds it (up to
    the 5 ms switch interval per frame, measured in bench_render.py).

    The "spawn" start method re-imports the parent's ``__main__`` module in
    the child, so a script that starts a worker needs the usual
    ``if __name__ == "__main__":`` guard.
    """

    what = "render worker"  # how its errors name it

    def __init__(
        self,
        cfg: CameraConfig,
        world_spec: WorldSpec,
        *,
        lighting: Lighting | None = None,  # None: the world's light (renderer.world_lighting)
        timeout_s: float = WORKER_TIMEOUT_S,
        rows: tuple[int, int] | None = None,
        renderer: str = DEFAULT_RENDERER,
    ) -> None:
        self.cfg = cfg
        self.renderer_name = renderer
        self.intrinsics = camera_intrinsics(cfg)
        if rows is not None:
            self.intrinsics = band_intrinsics(self.intrinsics, rows)
            rows = (int(rows[0]), int(rows[1]))
        self.rows = rows
        self.timeout_s = float(timeout_s)
        self._start(_worker_main, (cfg.model_dump(), world_spec.model_dump(),
                                   astuple(lighting if lighting is not None else world_lighting(world_spec)), rows,
                                   renderer), "gatenav-render")

    def _start(self, target, args: tuple, name: str) -> None:
        """Spawn ``target(conn, *args)`` (a subclass gives its own process body: ``aideck.AideckWorker``)."""
        self._closed = True  # until started, so __del__ of a half-built worker is harmless
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=target, args=(child, *args), name=name, daemon=True)
        self._proc.start()
        child.close()  # the parent keeps only its end: EOF when the worker dies
        self._closed = False
        self._ready = False
        self._pending: set[int] = set()
        self._done: dict[int, np.ndarray | BaseException] = {}

    # -- lifecycle
    def __enter__(self) -> "RenderWorker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    @property
    def alive(self) -> bool:
        return not self._closed and self._proc.is_alive()

    @property
    def pending(self) -> int:
        """Frames submitted and not yet collected."""
        return len(self._pending) + len(self._done)

    def wait_ready(self, timeout: float | None = None) -> None:
        """Block until the worker has built its world (optional; collect waits anyway)."""
        self._pump(lambda: self._ready, timeout, "its start-up")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self._proc.is_alive():
                try:
                    self._conn.send(None)
                except Exception:
                    pass
            deadline = time.monotonic() + 5.0
            while self._proc.is_alive() and time.monotonic() < deadline:
                self._drain()
                self._proc.join(timeout=0.05)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout=2.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(timeout=2.0)
        finally:
            try:
                self._conn.close()
            except Exception:
                pass
            self._pending.clear()
            self._done.clear()

    # -- frames
    def submit(self, seq: int, body_pos, body_quat, gate_poses=None) -> None:
        """Draw frame ``seq`` from this body pose; ``gate_poses`` ({name: (x, y, yaw, z)}) moves the
        world's moving gates there first (they stay there for later frames)."""
        self._request(int(seq), (tuple(map(float, body_pos)), tuple(map(float, body_quat)),
                                 dict(gate_poses) if gate_poses else None))

    def _request(self, seq: int, args: tuple) -> None:
        """Send ``(seq, *args)`` to the process: its frame ``seq`` is then pending."""
        if self._closed:
            raise RuntimeError(f"{self.what} is closed")
        if seq in self._pending or seq in self._done:
            raise ValueError(f"{self.what}: frame {seq} is already pending")
        self._pending.add(seq)
        try:
            self._conn.send((seq, *args))
        except (OSError, ValueError) as err:
            self._pending.discard(seq)
            self._proc.join(timeout=1.0)
            raise RuntimeError(
                f"{self.what} (pid {self._proc.pid}) died (exit code {self._proc.exitcode}) ({err})"
            ) from None

    def collect(self, seq: int, timeout: float | None = None) -> np.ndarray:
        seq = int(seq)
        if seq not in self._done:
            if self._closed:
                raise RuntimeError(f"{self.what} is closed")
            if seq not in self._pending:
                raise KeyError(f"{self.what}: frame {seq} was never submitted")
        return self._take(self._done, seq, timeout, f"frame {seq}")

    # -- internals
    def _take(self, store: dict, seq: int, timeout: float | None, what: str):
        """``store[seq]`` once the worker has sent it (pumping the pipe until then), removed; an error
        the worker sent for it is raised here."""
        if seq not in store:
            self._pump(lambda: seq in store, timeout, what)
        out = store.pop(seq)
        if isinstance(out, BaseException):
            raise out
        return out

    def _handle(self, msg) -> None:
        kind, seq, payload = msg
        if kind == "ready":
            self._ready = True
        elif kind == "fatal":
            raise RuntimeError(f"{self.what} failed to start:\n{payload}")
        elif kind == "frame":
            self._pending.discard(seq)
            self._done[seq] = payload
        elif kind == "error":
            self._pending.discard(seq)
            self._done[seq] = RuntimeError(f"{self.what} failed on frame {seq}:\n{payload}")

    def _drain(self) -> None:
        try:
            while self._conn.poll(0):
                self._conn.recv()
        except (OSError, ValueError, EOFError):
            pass

    def _pump(self, done, timeout: float | None, what: str) -> None:
        limit = self.timeout_s if timeout is None else float(timeout)
        deadline = time.monotonic() + limit
        while not done():
            remaining = deadline - time.monotonic()
            try:
                ready = self._conn.poll(max(0.001, min(0.25, remaining)))
                msg = self._conn.recv() if ready else None
            except (EOFError, OSError, ValueError):
                self._proc.join(timeout=1.0)
                raise RuntimeError(
                    f"{self.what} (pid {self._proc.pid}) died (exit code {self._proc.exitcode}) "
                    f"while waiting for {what}"
                ) from None
            if msg is None:
                if not self._proc.is_alive():
                    raise RuntimeError(
                        f"{self.what} (pid {self._proc.pid}) died (exit code {self._proc.exitcode}) "
                        f"while waiting for {what}"
                    )
                if remaining <= 0:
                    raise RuntimeError(f"{self.what}: no {what} within {limit:.1f} s")
                continue
            self._handle(msg)
