"""The simulated GAP8: camera frames in, framed gate detections out on the AI-deck UART.

On the real AI-deck the GAP8 takes a Himax frame, runs the network (the
paper's CNN closes the loop at 30 Hz) and sends the corners over UART to the
STM32, where the IBVS runs. Here, on the simulated clock:

1. a frame becomes available (capture time + camera latency);
2. if the GAP8 is idle it starts an inference, else the frame is dropped
   (one inference at a time, as on the 8-core cluster running one network);
3. ``inference_latency_s`` later the result is encoded (CPX frame with the
   gate-detection payload, ``gatenav.hal.aideck.gate_protocol``);
4. the bytes go out on the UART once their time on the wire at ``baud`` has
   passed, so the flight side sees them ``latency + inference + wire`` after
   capture.

The GAP8 keeps its own clock, as on hardware: microseconds since it booted,
which is not the flight side's HAL clock. It booted ``GAP8_UPTIME_AT_START_S``
before the HAL clock's zero (the deck is powered before the flight program
starts), and :meth:`SimulatedGap8.reboot` restarts it (and the sequence
numbers). Detections carry the frame's capture time on that clock and the
GAP8's own capture-to-send time (``age_at_send_s``, protocol version 2); the
flight side ages them from capture (``gatenav.hal.aideck.gate_link``).

A status heartbeat goes out at ``status_rate_hz``, stamped with the GAP8's
time as it is queued for the UART. The detector runs in this
process at step 2; its output is only *released* at step 3, so the latency
the flight side sees is the configured one whatever the host's speed. A
detector that says ``deferred`` (the AI-deck worker's network,
``gatenav.sitl.camera.aideck.WorkerNetwork``, computed in another process
ahead of need) is asked for the frame's output at step 3 instead, when the
message is due: the same bytes, with the most time for it to be ready.
Whoever else wants the bytes on the wire (the MAVLink endpoint tunnels them)
subscribes with :meth:`SimulatedGap8.on_bytes`; the UART stays the GAP8's.
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Callable

import numpy as np

from gatenav.sitl.config import Gap8Config
from gatenav.hal.aideck.gate_protocol import Gap8Status, GateDetection, encode_message
from gatenav.hal.interfaces import ByteStream
from gatenav.hal.aideck.serial_link import BITS_PER_BYTE_8N1
from gatenav.hal.types import Frame
from gatenav.perception.detector import GateDetector

# How long the simulated GAP8 has been up when the HAL clock reads 0. Any value would do; it is not 0 so
# that nothing on the flight side can get away with comparing the two clocks (on hardware they differ
# by however long the deck was powered before the flight program started).
GAP8_UPTIME_AT_START_S = 7.25


def corner_error(true_uv, inside, corners, visible) -> tuple[float, int]:
    """(sum of squared pixel distances, count) over the corners both in the image and reported visible.

    Plain floats (numpy's calls on four corners cost ~100 us a frame); the sums in numpy's order, du^2 + dv^2
    a corner, then the corners in turn, so the score is the numpy version's to the last bit."""
    inside = np.asarray(inside, dtype=bool).tolist()
    seen = np.asarray(visible, dtype=bool).tolist()
    got = np.asarray(corners, dtype=float).tolist()
    true = np.asarray(true_uv, dtype=float).tolist()
    total, n = 0.0, 0
    for k in range(len(inside)):
        if inside[k] and seen[k]:
            du, dv = got[k][0] - true[k][0], got[k][1] - true[k][1]
            total += du * du + dv * dv
            n += 1
    return total, n


class SimulatedGap8:
    def __init__(self, cfg: Gap8Config, detector: GateDetector, uart: ByteStream, baud: int,
                 truth=None) -> None:
        self.cfg = cfg
        self.detector = detector
        # truth(frame) -> ((4, 2) true uv, (4,) in image) or None: scores a network against the
        # ground truth in flight (the simulator's business, never sent to the flight side)
        self.truth = truth
        self._err_sq = 0.0
        self._err_n = 0
        self._err_frames = 0
        self._false_gate = 0
        self._missed_gate = 0
        self._frame_err: list[float] = []
        self.uart = uart
        self._listeners: list[Callable[[bytes], None]] = []
        self.byte_time_s = BITS_PER_BYTE_8N1 / float(baud)
        self.last_frame_seq = -1
        self._busy_until = -math.inf
        self._results: deque = deque()  # (release time, frame, its estimate or None: asked at release)
        self._wire: deque = deque()  # (time the last byte is out, bytes)
        self._wire_free_at = 0.0
        self._det_seq = 0
        self._status_seq = 0
        self._next_status = 0.0
        # the earliest release, status message or byte on the wire: before it, and without a new frame
        # (``last_frame_seq``), ``on_tick`` does nothing (the simulator then does not call it)
        self.next_event = 0.0
        self._t_prev = None
        self._boot_t = -GAP8_UPTIME_AT_START_S  # HAL time of the GAP8's clock zero
        self.reboots = 0
        self._inference_times: deque = deque(maxlen=64)
        self._host_infer_s = 0.0  # this machine's wall time in the detector (the RTF's budget, not the GAP8's)
        self.frames_seen = 0
        self.frames_dropped = 0
        self.inferences = 0
        self.detections_sent = 0
        self.gates_seen = 0
        self.status_sent = 0
        self.bytes_sent = 0
        self.write_shortfall = 0  # bytes the transport did not take (nobody reading a pty)

    def on_tick(self, t: float, frame: Frame | None) -> None:
        if frame is not None and frame.seq != self.last_frame_seq:
            self.last_frame_seq = frame.seq
            self.frames_seen += 1
            if frame.timestamp < self._boot_t:
                self.frames_dropped += 1  # exposed before this boot: the GAP8 was not running
            elif t + 1e-12 >= self._busy_until:
                self._infer(t, frame)
            else:
                self.frames_dropped += 1
        while self._results and self._results[0][0] <= t + 1e-12:
            _, frame, est = self._results.popleft()
            self._send(self._detection(frame, est if est is not None else self._detect(frame)), t)
        if self.cfg.status_rate_hz > 0 and t + 1e-12 >= self._next_status:
            self._next_status = t + 1.0 / self.cfg.status_rate_hz
            self._send(self._status(t), t)
        while self._wire and self._wire[0][0] <= t + 1e-12:
            data = self._wire.popleft()[1]
            n = self.uart.write(data)
            self.bytes_sent += n
            self.write_shortfall += len(data) - n
            for cb in self._listeners:
                cb(data)  # every byte put on the wire, whether or not the transport took it
        self._plan()

    def _plan(self) -> None:
        """``next_event``: the first of the pending releases, the next status message and the wire's next chunk."""
        nxt = self._results[0][0] if self._results else math.inf
        if self.cfg.status_rate_hz > 0 and self._next_status < nxt:
            nxt = self._next_status
        if self._wire and self._wire[0][0] < nxt:
            nxt = self._wire[0][0]
        self.next_event = nxt

    def clock(self, t: float) -> float:
        """The GAP8's clock (seconds since it booted) at HAL time ``t``."""
        return t - self._boot_t

    def reboot(self, t: float) -> None:
        """Restart the GAP8 at HAL time ``t``: what it had not yet put on the wire is lost, its clock
        and both sequence numbers start again from zero (a flight side must notice, see gate_link)."""
        self._boot_t = t
        self._busy_until = -math.inf
        self._results.clear()
        self._wire.clear()
        self._wire_free_at = t
        self._det_seq = 0
        self._status_seq = 0
        self._next_status = t
        self._inference_times.clear()
        self.reboots += 1
        self._plan()

    def on_bytes(self, callback: Callable[[bytes], None]) -> None:
        """Call ``callback(data)`` with each chunk written to the UART, once it is on the wire."""
        self._listeners.append(callback)

    def _infer(self, t: float, frame: Frame) -> None:
        est = None if getattr(self.detector, "deferred", False) else self._detect(frame)
        lat = self.cfg.inference_latency_s
        self._busy_until = t + lat
        self.inferences += 1
        self._inference_times.append(t)
        self._results.append((t + lat, frame, est))

    def _detect(self, frame: Frame):
        w0 = time.perf_counter()
        est = self.detector.detect(frame)
        self._host_infer_s += time.perf_counter() - w0
        return est

    def _detection(self, frame: Frame, est) -> GateDetection:
        """The message of ``frame``'s inference, as it is released (counted and scored then: the
        report's detections are the ones sent, whenever the network ran)."""
        if est.n_visible:
            self.gates_seen += 1
        if self.truth is not None:
            self._score(frame, est)
        # tolist: the same Python floats and bools as float() and bool() of each element, ~7 us sooner
        corners = tuple(map(tuple, np.asarray(est.corners_px, dtype=float).tolist()))
        msg = GateDetection(
            seq=self._det_seq & 0xFFFFFFFF,
            capture_time_s=self.clock(frame.timestamp),
            corners_px=corners,  # type: ignore[arg-type]
            visible=tuple(np.asarray(est.visible, dtype=bool).tolist()),  # type: ignore[arg-type]
            confidence=float(est.confidence),
            model_id=int(self.detector.model_id),
            image_size=tuple(self.detector.image_size),  # type: ignore[arg-type]
        )
        self._det_seq += 1
        return msg

    def _score(self, frame: Frame, est) -> None:
        tr = self.truth(frame)
        inside = () if tr is None else np.asarray(tr[1], dtype=bool).tolist()
        if not any(inside):
            self._false_gate += est.n_visible > 0
            return
        if est.n_visible == 0:
            self._missed_gate += 1
            return
        total, n = corner_error(tr[0], inside, est.corners_px, est.visible)
        if n:
            self._err_sq += total / 2.0
            self._err_n += n
            self._err_frames += 1
            self._frame_err.append(math.sqrt(total / n / 2.0))

    def _status(self, t: float) -> Gap8Status:
        ts = self._inference_times
        fps = (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 1 and ts[-1] > ts[0] else 0.0
        msg = Gap8Status(
            seq=self._status_seq & 0xFFFFFFFF,
            time_s=self.clock(max(t, self._wire_free_at)),  # when it goes onto the UART
            model_id=int(self.detector.model_id),
            fps=float(fps),
            inference_ms=1e3 * self.cfg.inference_latency_s,
            frames_dropped=self.frames_dropped & 0xFFFFFFFF,
            flags=0,
        )
        self._status_seq += 1
        return msg

    def _send(self, msg, t: float) -> None:
        start = max(t, self._wire_free_at)
        if isinstance(msg, GateDetection):  # the GAP8 measures its own capture-to-send time
            # dataclasses.replace's field-by-field copy, positionally (~3 us sooner)
            msg = GateDetection(msg.seq, msg.capture_time_s, msg.corners_px, msg.visible, msg.confidence,
                                msg.model_id, msg.image_size, self.clock(start) - msg.capture_time_s)
        data = encode_message(msg)
        done = start + len(data) * self.byte_time_s
        self._wire_free_at = done
        self._wire.append((done, data))
        if isinstance(msg, GateDetection):
            self.detections_sent += 1
        else:
            self.status_sent += 1

    def report(self) -> dict:
        return {
            "detector": self.detector.name,
            "frames_seen": self.frames_seen,
            "frames_dropped_busy": self.frames_dropped,
            "inferences": self.inferences,
            "detections_sent": self.detections_sent,
            "detections_with_gate": self.gates_seen,
            "status_sent": self.status_sent,
            "bytes_sent": self.bytes_sent,
            "bytes_not_taken": self.write_shortfall,
            "reboots": self.reboots,
            "inference_latency_s": self.cfg.inference_latency_s,
            "host_inference_ms_per_frame": round(1e3 * self._host_infer_s / self.inferences, 3) if self.inferences else None,
            **({} if self.truth is None else {
                # per coordinate, over corners both in the image and reported visible (Table II's RMSE)
                "in_flight_rmse_px": math.sqrt(self._err_sq / self._err_n) if self._err_n else None,
                "in_flight_median_frame_rmse_px": float(np.median(self._frame_err)) if self._frame_err else None,
                "in_flight_p90_frame_rmse_px": float(np.percentile(self._frame_err, 90)) if self._frame_err else None,
                "in_flight_scored_frames": self._err_frames,
                "in_flight_missed_gate_frames": self._missed_gate,
                "in_flight_false_gate_frames": self._false_gate,
            }),
        }
