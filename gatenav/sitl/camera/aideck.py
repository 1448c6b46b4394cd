"""The simulated AI-deck in a second process: the Himax frame and the GAP8's network off the loop's path.

``AideckWorker`` is one "spawn" process that, for each capture the pipeline submits (sequence number,
capture time, body pose, velocity, body rates, the moving gates), draws the whole frame with a renderer
of its own, post-processes it with its own copy of the camera's random stream (the generator's state
when the pipeline was built; frames are drawn strictly in capture order, so its draws are the ones the
in-process pipeline would make) and runs the GAP8's network on it (``build_detector`` in the worker).
It sends the image back as soon as it is post-processed, then the network's estimate; the pipeline
collects the image when the frame is due (capture + ``latency_s``), and the simulated GAP8
(``gatenav.sitl.gap8``), which keeps all of its timing (busy, drops, latency, UART bytes, status,
reboots), takes the estimate through ``WorkerNetwork`` when its message is due (capture + latency +
``inference_latency_s``) instead of running the network itself. The loop waits only if the worker
is late.

The network is a pure function of the image, so the flight is the same bytes as with the camera
drawn in-process with ``render_workers: 0`` (whole frames: bands differ from a whole frame by a pixel
in ~25,000, ``bands``) and the network run by the GAP8 (tests/test_aideck_worker.py). The oracle
needs no pixels and stays in-process: the worker then draws frames only.

Why one process for the whole frame: with the "gl" renderer a 160x160 frame is ~0.75 ms, and the
network ~1.2 ms (int8 onnxruntime, one thread), both under the ~2 ms of wall time that the 20 ms
latency is at 10x real time, so they overlap with physics, firmware and estimator on a second core
instead of splitting a frame that is already cheap.
"""

from __future__ import annotations

import os
import time
import traceback
from dataclasses import astuple

import numpy as np

from gatenav.hal.config_base import ConfigError
from gatenav.hal.types import Frame, Pose
from gatenav.perception.detector import GateDetector, GateEstimate
from gatenav.sitl.sensors.config import CameraConfig
from gatenav.sitl.world import WorldSpec

from .himax import HimaxCamera
from .renderer import Lighting
from .worker import WORKER_TIMEOUT_S, RenderWorker

AIDECK_PROCESS = "gatenav-aideck"
# network outputs kept for the GAP8 to ask for: 8.5 s of frames at 30 Hz, far beyond any inference latency
KEEP_ESTIMATES = 256


def _generator(state: dict) -> np.random.Generator:
    """A generator in exactly ``state`` (``Generator.bit_generator.state``)."""
    bit_generator = getattr(np.random, state["bit_generator"])()
    bit_generator.state = state
    return np.random.Generator(bit_generator)


def build_network(network: tuple) -> GateDetector:
    """The GAP8's network from ``build_detector``'s ``(name, weights, precision, runtime[, exact_int8])``, as
    the AI-deck worker builds it (one thread; exact int8 unless the fifth says otherwise): the worker's, and
    the loop's process's copy for the frames ``main_network_every`` gives it, are then the same network."""
    from gatenav.perception.registry import build_detector

    name, weights, precision, runtime, *exact = network
    return build_detector(name, weights, precision, runtime, threads=1, exact_int8=exact[0] if exact else True)


def _aideck_main(conn, cfg_data: dict, spec_data: dict, lighting: tuple, renderer_name: str, rng_state: dict,
                 network: tuple | None) -> None:
    """Body of the AI-deck process: its renderer, the camera's noise stream and the network; a frame per request."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle; it closes us
    parent = os.getppid()
    renderer = None
    try:
        cfg = CameraConfig.model_validate(cfg_data)
        camera = HimaxCamera(cfg, _generator(rng_state), WorldSpec.model_validate(spec_data),
                             lighting=Lighting(*lighting), renderer=renderer_name)
        renderer = camera.make_renderer()
        detector = None if network is None else build_network(network)
    except ConfigError as err:  # the network's weights: the parent raises it as its own
        conn.send(("config_error", -1, str(err)))
        return
    except BaseException:
        conn.send(("fatal", -1, traceback.format_exc()))
        return
    conn.send(("ready", os.getpid(),
               None if detector is None else (detector.name, int(detector.model_id), tuple(detector.image_size))))
    clock = time.perf_counter
    try:
        while True:
            if not conn.poll(1.0):
                if os.getppid() != parent:  # orphaned: the parent died without closing us
                    break
                continue
            msg = conn.recv()
            if msg is None:
                break
            seq, t, pos, quat, vel, w_body, gate_poses, run_network = msg
            try:
                w0 = clock()
                if gate_poses:
                    renderer.set_gate_poses(gate_poses)
                raw = camera.render_raw(renderer, pos, quat)
                w1 = clock()
                img = camera.postprocess(raw, quat, vel, w_body)
                conn.send(("frame", seq, (img, (w1 - w0, clock() - w1))))  # first: the flight side's is due first
            except Exception:
                conn.send(("error", seq, traceback.format_exc()))
                continue
            if detector is None or not run_network:  # none, or this frame's runs in the loop's process
                continue
            try:
                w0 = clock()
                est = detector.detect(Frame(img, t, camera.intrinsics, seq, Pose(pos, quat)))
                conn.send(("estimate", seq, (est, clock() - w0)))
            except Exception:
                conn.send(("estimate_error", seq, traceback.format_exc()))
    except (EOFError, OSError, BrokenPipeError):
        pass  # the parent went away
    finally:
        try:
            renderer.close()
        except Exception:
            pass


class AideckWorker(RenderWorker):
    """The simulated AI-deck in a "spawn" process: whole frames, post-processed, and the network's estimate.

    ``camera``: the pipeline's ``HimaxCamera`` (its config, world, light, renderer name, and its rng,
    whose state the worker starts from: the pipeline must then draw nothing from it). ``network``:
    ``build_detector``'s ``(name, weights, precision, runtime)``, or None for frames only.
    ``submit(seq, t, pos, quat, vel, w_body, gate_poses)`` returns at once; ``collect(seq)`` gives
    ``(image, (render_s, postprocess_s))`` and ``collect_estimate(seq)`` ``(estimate, network_s)`` (the
    last ``KEEP_ESTIMATES`` frames' are kept). Frames are submitted in capture order. Errors as ``RenderWorker``'s (a dead or stalled worker is a RuntimeError within
    ``timeout_s``), and a ``ConfigError`` from building the network is raised here as itself."""

    what = "AI-deck worker"

    def __init__(self, camera: HimaxCamera, network: tuple | None = None,
                 timeout_s: float = WORKER_TIMEOUT_S) -> None:
        if camera.world_spec is None:
            raise ValueError("AideckWorker needs the camera's world_spec")
        self.cfg = camera.cfg
        self.renderer_name = camera.renderer_name
        self.intrinsics = camera.intrinsics
        self.rows = None
        self.timeout_s = float(timeout_s)
        self.network_args = None if network is None else tuple(network)
        self.network = None  # (name, model_id, image_size) of the worker's network, once it is ready
        self._estimates: dict[int, tuple | BaseException] = {}
        self._start(_aideck_main, (camera.cfg.model_dump(), camera.world_spec.model_dump(), astuple(camera.lighting),
                                   camera.renderer_name, camera.rng.bit_generator.state,
                                   self.network_args), AIDECK_PROCESS)

    def submit(self, seq: int, t: float, body_pos, body_quat, body_vel, body_omega, gate_poses=None,
               network: bool = True) -> None:
        """Frame ``seq`` captured at ``t`` from this body pose, world velocity and body rates (the blur);
        ``gate_poses`` moves the moving gates there first; ``network``: run the network on it (if there is
        one; false: the caller runs it on the image)."""
        f = float
        self._request(int(seq), (f(t), tuple(map(f, body_pos)), tuple(map(f, body_quat)), tuple(map(f, body_vel)),
                                 tuple(map(f, body_omega)), dict(gate_poses) if gate_poses else None, bool(network)))

    def collect_estimate(self, seq: int, timeout: float | None = None) -> tuple:
        """The network's ``(estimate, host seconds)`` for frame ``seq`` (submitted, with a network)."""
        seq = int(seq)
        if seq not in self._estimates:
            if self._closed:
                raise RuntimeError(f"{self.what} is closed")
            if self.network_args is None:
                raise RuntimeError(f"{self.what} runs no network")
        return self._take(self._estimates, seq, timeout, f"the network's output for frame {seq}")

    def _handle(self, msg) -> None:
        kind, seq, payload = msg
        if kind == "config_error":
            raise ConfigError(payload)
        if kind == "ready":
            self.network = payload
        elif kind in ("estimate", "estimate_error"):
            self._estimates[seq] = (payload if kind == "estimate"
                                    else RuntimeError(f"{self.what}: the network failed on frame {seq}:\n{payload}"))
            if len(self._estimates) > KEEP_ESTIMATES:  # frames the GAP8 dropped: never asked for
                del self._estimates[min(self._estimates)]
            return
        super()._handle(msg)


class WorkerNetwork(GateDetector):
    """The network the AI-deck worker runs, as the simulated GAP8 sees it: its name, model id and input
    size, and ``detect(frame)`` = the estimate made for that frame (``estimate(frame)``: the worker's, or
    the same network's in this process for the frames ``main_network_every`` gives it).
    ``deferred``: the GAP8 asks for it when the detection is due, not when its inference starts."""

    deferred = True

    def __init__(self, info: tuple, estimate) -> None:
        self.name, self.model_id, image_size = info
        self.image_size = tuple(image_size)
        self._estimate = estimate

    def detect(self, frame: Frame) -> GateEstimate:
        return self._estimate(frame)
