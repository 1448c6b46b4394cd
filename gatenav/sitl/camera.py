"""The AI-deck's Himax HM01B0 camera: pinhole model, renderer, post-processing.

Conventions
-----------
* Sensor: 324 x 244 greyscale pixels, ``focal_px`` = 166.7 (f = 0.6 mm over
  3.6 um pixels, ~88 deg horizontal FOV), principal point at the sensor's
  centre, no lens distortion (``config.CameraConfig``).
* Output image: ``output: crop`` is the centre ``crop_size`` window of the
  sensor at full resolution (no scaling; 160 x 160 gives fx = fy = 166.7,
  cx = cy = 79.5, ~51 deg FOV); ``output: full`` is the whole sensor. Only the
  output image is rendered.
* Pixels: u to the right, v down; integer (u, v) are pixel *centres*, so
  pixel (0, 0) covers [-0.5, 0.5]^2 and the principal point of a W x H image
  is ((W - 1) / 2, (H - 1) / 2). ``image[v, u]``.
* Camera (optical) frame: z forward along the body's +x, x right (body -y),
  y down (body -z); then pitched up by ``mount_pitch_up_deg`` about the body
  y axis; origin at ``mount_position_m`` in the body frame (FLU).
  ``R_world_from_cam`` has the camera axes as columns.
* ``project_points`` (``gatenav.hal.camera_model``) is the pinhole truth; the renderer's view and
  projection matrices are built (and tested) so that a point projected to
  (u, v) renders in pixel (round(u), round(v)). TinyRenderer samples pixel
  column k at window x = k and image row r at window y = H - 1 - r (row 0 is
  the top), which ``projection_matrix`` accounts for.

Post-processing (``postprocess``), in the caller's process with the
caller's ``numpy.random.Generator``: optional motion blur (a directional box
blur along the image motion at the image centre over ``exposure_s``),
vignetting (a cos^4 falloff scaled so the *full sensor's* corners lose
``vignetting``; a crop sees less of it), additive Gaussian read noise
(``noise_std_dn``), rounding and clipping to uint8.

``RenderWorker`` renders in a second process (its own PyBullet DIRECT client
with the same world), so rendering overlaps with physics; it returns the
raw greyscale image, bit-identical to ``render_raw`` in-process. A worker
can render one horizontal band of the image (``band_intrinsics``), so that
several share a frame: TinyRenderer's cost is per covered pixel (~3.5 ms per
full 160 x 160 layer on this machine), so two half-frames on two cores take
half the wall time of one frame.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import time
import traceback
from dataclasses import astuple, dataclass, replace

import numpy as np
import pybullet as p

from gatenav.sitl.config import CameraConfig
from gatenav.hal.camera_model import CameraModel, CameraMount, in_image, project_points, sensor_window  # noqa: F401
from gatenav.hal.camera_model import body_from_camera_rotation as _body_from_camera_rotation
from gatenav.hal.camera_model import camera_pose as _camera_pose
from gatenav.hal.camera_model import vignetting_gain as _vignetting_gain
from gatenav.hal.geometry import quat_to_matrix
from gatenav.hal.types import CameraIntrinsics

from .world import WorldSpec, build_world

NEAR_M = 0.02  # near clip plane; the camera sits 2.5 cm behind the deck's front edge
FAR_M = 30.0
# translational motion blur needs a depth; the image motion is evaluated for a scene this far away
BLUR_DEPTH_M = 2.0
WORKER_TIMEOUT_S = 30.0  # collect() gives up after this long (covers the worker's start-up)


@dataclass(frozen=True)
class Lighting:
    """TinyRenderer's single directional light (our choice: an indoor, mostly diffuse look)."""

    direction: tuple[float, float, float] = (0.35, 0.25, 1.0)  # towards the light
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    distance: float = 2.5  # shadow-map light position = direction * distance (inside a 3 m room)
    ambient: float = 0.7
    diffuse: float = 0.35
    specular: float = 0.0


DEFAULT_LIGHTING = Lighting()

_GL_FROM_CV = np.diag([1.0, -1.0, -1.0])  # OpenGL camera: x right, y up, z backwards


# --------------------------------------------------------------------------- geometry (gatenav.hal.camera_model)


def _window(cfg: CameraConfig):
    full = cfg.output == "full"
    w, h = cfg.sensor_size if full else cfg.crop_size
    return sensor_window(cfg.sensor_size, cfg.focal_px, None if full else cfg.crop_size,
                         name=f"himax_hm01b0_{cfg.output}_{w}x{h}")


def crop_offset(cfg: CameraConfig) -> tuple[int, int]:
    """(x0, y0): the output image's pixel (0, 0) is sensor pixel (x0, y0)."""
    return _window(cfg)[1]


def camera_intrinsics(cfg: CameraConfig) -> CameraIntrinsics:
    """Pinhole intrinsics of the image actually produced (crop or full sensor)."""
    return _window(cfg)[0]


def camera_mount(cfg: CameraConfig) -> CameraMount:
    return CameraMount(tuple(cfg.mount_position_m), cfg.mount_pitch_up_deg)


def camera_model(cfg: CameraConfig) -> CameraModel:
    """The simulated camera as the shared model: intrinsics of the output image and the mount."""
    return CameraModel(camera_intrinsics(cfg), camera_mount(cfg))


def body_from_camera_rotation(cfg: CameraConfig) -> np.ndarray:
    """R_body_from_cam (3, 3): camera axes as columns in FLU, pitched up by mount_pitch_up_deg."""
    return _body_from_camera_rotation(cfg.mount_pitch_up_deg)


def camera_pose(cfg: CameraConfig, body_pos, body_quat_xyzw) -> tuple[np.ndarray, np.ndarray]:
    """(cam_pos (3,), R_world_from_cam (3, 3)) for a body pose (position, quaternion xyzw)."""
    return _camera_pose(camera_mount(cfg), body_pos, body_quat_xyzw)


def view_matrix(cam_pos, R_world_from_cam) -> list[float]:
    """PyBullet view matrix (16 floats, column-major) for a camera pose."""
    r_gl = np.asarray(R_world_from_cam, dtype=float) @ _GL_FROM_CV
    m = np.eye(4)
    m[:3, :3] = r_gl.T
    m[:3, 3] = -r_gl.T @ np.asarray(cam_pos, dtype=float)
    return m.flatten(order="F").tolist()


def projection_matrix(intrinsics: CameraIntrinsics, near: float = NEAR_M, far: float = FAR_M) -> list[float]:
    """OpenGL projection (16 floats, column-major) that reproduces ``project_points`` in TinyRenderer.

    NDC x = 2 u / W - 1 (TinyRenderer samples column k at window x = k) and
    NDC y = 1 - 2 (v + 1) / H (row r is window y = H - 1 - r), both verified
    against the segmentation mask in tests/test_camera.py.
    """
    w, h = intrinsics.width, intrinsics.height
    m = np.zeros((4, 4))
    m[0, 0] = 2.0 * intrinsics.fx / w
    m[0, 2] = 1.0 - 2.0 * intrinsics.cx / w
    m[1, 1] = 2.0 * intrinsics.fy / h
    m[1, 2] = 2.0 * (intrinsics.cy + 1.0) / h - 1.0
    m[2, 2] = -(far + near) / (far - near)
    m[2, 3] = -2.0 * far * near / (far - near)
    m[3, 2] = -1.0
    return m.flatten(order="F").tolist()


# --------------------------------------------------------------------------- rendering


def rgb_to_grey(rgba: np.ndarray) -> np.ndarray:
    """ITU-R BT.601 luminance of an (H, W, 3|4) uint8 image, as uint8."""
    a = rgba.astype(np.uint32)
    return ((a[..., 0] * 299 + a[..., 1] * 587 + a[..., 2] * 114 + 500) // 1000).astype(np.uint8)


def render_raw(
    client: int,
    intrinsics: CameraIntrinsics,
    cam_pos,
    R_world_from_cam,
    *,
    shadows: bool = False,
    segmentation: bool = False,
    lighting: Lighting = DEFAULT_LIGHTING,
):
    """Render greyscale (H, W) uint8 with TinyRenderer; with ``segmentation`` also (H, W) int32 body ids (-1: none)."""
    w, h = intrinsics.width, intrinsics.height
    flags = 0 if segmentation else p.ER_NO_SEGMENTATION_MASK
    out = p.getCameraImage(
        w,
        h,
        viewMatrix=view_matrix(cam_pos, R_world_from_cam),
        projectionMatrix=projection_matrix(intrinsics),
        renderer=p.ER_TINY_RENDERER,
        flags=flags,
        shadow=1 if shadows else 0,
        lightDirection=list(lighting.direction),
        lightColor=list(lighting.color),
        lightDistance=lighting.distance,
        lightAmbientCoeff=lighting.ambient,
        lightDiffuseCoeff=lighting.diffuse,
        lightSpecularCoeff=lighting.specular,
        physicsClientId=client,
    )
    rgba = np.asarray(out[2], dtype=np.uint8).reshape(h, w, 4)
    grey = rgb_to_grey(rgba)
    if not segmentation:
        return grey
    seg = np.asarray(out[4]).reshape(h, w).astype(np.int64)
    body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1).astype(np.int32)
    return grey, body


# --------------------------------------------------------------------------- post-processing


def vignetting_gain(cfg: CameraConfig) -> np.ndarray:
    """(H, W) float32 gain of the output image: 1 at the sensor centre, 1 - vignetting at its corners."""
    sw, sh = cfg.sensor_size
    return _vignetting_gain(camera_intrinsics(cfg), cfg.vignetting, ((sw - 1) / 2.0) ** 2 + ((sh - 1) / 2.0) ** 2)


def blur_vector(
    cfg: CameraConfig, intrinsics: CameraIntrinsics, body_quat=None, body_vel=None, body_omega=None, depth_m: float = BLUR_DEPTH_M
) -> tuple[float, float]:
    """Image motion (du, dv) in pixels over the exposure, at the image centre.

    ``body_vel``: world-frame velocity (m/s), needs ``body_quat``;
    ``body_omega``: body-frame angular velocity (rad/s), as ``TruthState``.
    A static point at depth d on the optical axis moves at
    u' = -fx (w_y + v_x / d), v' = fy (w_x - v_y / d) (camera-frame w, v).
    Roll about the optical axis and motion along it (radial blur) are left out.
    """
    r_bc = body_from_camera_rotation(cfg)
    w_b = np.zeros(3) if body_omega is None else np.asarray(body_omega, dtype=float)
    w_c = r_bc.T @ w_b
    v_c = np.zeros(3)
    if body_vel is not None:
        if body_quat is None:
            raise ValueError("blur_vector: body_vel (world frame) needs body_quat")
        r_wb = quat_to_matrix(body_quat)
        v_cam_b = r_wb.T @ np.asarray(body_vel, dtype=float) + np.cross(w_b, np.asarray(cfg.mount_position_m, dtype=float))
        v_c = r_bc.T @ v_cam_b
    du = -intrinsics.fx * (w_c[1] + v_c[0] / depth_m)
    dv = intrinsics.fy * (w_c[0] - v_c[1] / depth_m)
    return float(du * cfg.exposure_s), float(dv * cfg.exposure_s)


def directional_box_blur(img: np.ndarray, du: float, dv: float) -> np.ndarray:
    """Average of the image shifted along the segment [-0.5, 0.5] * (du, dv) (edges clamped)."""
    length = math.hypot(du, dv)
    img = np.asarray(img, dtype=np.float32)
    if length < 0.5:
        return img
    n = int(math.ceil(length)) + 1
    ts = np.linspace(-0.5, 0.5, n)
    shifts = {(int(round(t * du)), int(round(t * dv))) for t in ts}
    pad = max(max(abs(a), abs(b)) for a, b in shifts)
    padded = np.pad(img, pad, mode="edge")
    h, w = img.shape
    acc = np.zeros_like(img)
    for t in ts:
        sx, sy = int(round(t * du)), int(round(t * dv))
        # the pixel at (u, v) integrates the scene at (u - shift): the image is swept by +shift
        acc += padded[pad - sy : pad - sy + h, pad - sx : pad - sx + w]
    return acc / n


def postprocess(
    cfg: CameraConfig,
    raw: np.ndarray,
    rng: np.random.Generator,
    gain: np.ndarray | None = None,
    blur_px: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """Blur (if cfg.motion_blur), vignetting, read noise, uint8. Deterministic given ``rng``'s state."""
    img = np.asarray(raw, dtype=np.float32)
    if cfg.motion_blur:
        img = directional_box_blur(img, *blur_px)
    if cfg.vignetting > 0:
        gain = vignetting_gain(cfg) if gain is None else gain
        if gain.shape != img.shape:
            raise ValueError(f"postprocess: image {img.shape} is not the camera's output size {gain.shape}")
        img = img * gain
    if cfg.noise_std_dn > 0:
        img = img + rng.standard_normal(img.shape, dtype=np.float32) * np.float32(cfg.noise_std_dn)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- camera


class HimaxCamera:
    """The simulated AI-deck camera: pose, projection, rendering and post-processing."""

    def __init__(
        self,
        cfg: CameraConfig,
        rng: np.random.Generator,
        world_spec: WorldSpec | None = None,
        lighting: Lighting = DEFAULT_LIGHTING,
    ) -> None:
        self.cfg = cfg
        self.rng = rng
        self.world_spec = world_spec
        self.lighting = lighting
        self.intrinsics = camera_intrinsics(cfg)
        self._gain = vignetting_gain(cfg)

    def pose(self, body_pos, body_quat) -> tuple[np.ndarray, np.ndarray]:
        return camera_pose(self.cfg, body_pos, body_quat)

    def project(self, body_pos, body_quat, points_world) -> tuple[np.ndarray, np.ndarray]:
        cam_pos, r = self.pose(body_pos, body_quat)
        return project_points(self.intrinsics, cam_pos, r, points_world)

    def render_raw(self, client: int, body_pos, body_quat, segmentation: bool = False):
        """Noise-free greyscale (and, if asked, the body-id mask) from a body pose."""
        cam_pos, r = self.pose(body_pos, body_quat)
        return render_raw(
            client, self.intrinsics, cam_pos, r, shadows=self.cfg.shadows, segmentation=segmentation, lighting=self.lighting
        )

    def postprocess(self, raw_grey: np.ndarray, body_quat=None, body_vel=None, body_omega=None) -> np.ndarray:
        blur = (0.0, 0.0)
        if self.cfg.motion_blur and (body_vel is not None or body_omega is not None):
            blur = blur_vector(self.cfg, self.intrinsics, body_quat, body_vel, body_omega)
        return postprocess(self.cfg, raw_grey, self.rng, self._gain, blur)

    def render(self, client: int, body_pos, body_quat, body_vel=None, body_omega=None) -> np.ndarray:
        """The frame the flight software sees: (H, W) uint8."""
        raw = self.render_raw(client, body_pos, body_quat)
        return self.postprocess(raw, body_quat, body_vel, body_omega)

    def make_worker(self, timeout_s: float = WORKER_TIMEOUT_S, rows: tuple[int, int] | None = None) -> "RenderWorker":
        if self.world_spec is None:
            raise ValueError("HimaxCamera.make_worker needs the world_spec")
        return RenderWorker(self.cfg, self.world_spec, lighting=self.lighting, timeout_s=timeout_s, rows=rows)


# --------------------------------------------------------------------------- render worker


def band_intrinsics(intrinsics: CameraIntrinsics, rows: tuple[int, int]) -> CameraIntrinsics:
    """Intrinsics of the horizontal band ``rows = (r0, r1)`` of an image: rendering every band and
    stacking them gives the whole image (measured: at most 1 pixel in 25,600 differs, by a few DN, where
    TinyRenderer's edge rule meets the band boundary)."""
    r0, r1 = int(rows[0]), int(rows[1])
    if not 0 <= r0 < r1 <= intrinsics.height:
        raise ValueError(f"band rows {rows} outside the image's 0..{intrinsics.height}")
    return replace(intrinsics, height=r1 - r0, cy=intrinsics.cy - r0)


def split_rows(height: int, n: int) -> list[tuple[int, int]]:
    """``n`` contiguous bands of nearly equal height covering rows 0..height."""
    n = max(1, min(int(n), int(height)))
    edges = [round(i * height / n) for i in range(n + 1)]
    return [(edges[i], edges[i + 1]) for i in range(n)]


def _worker_main(conn, cfg_data: dict, spec_data: dict, lighting: tuple, rows) -> None:
    """Body of the render process: its own DIRECT client, the same world, render on request."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle; it closes us
    parent = os.getppid()
    client = None
    try:
        cfg = CameraConfig.model_validate(cfg_data)
        spec = WorldSpec.model_validate(spec_data)
        light = Lighting(*lighting)
        client = p.connect(p.DIRECT)
        build_world(client, spec)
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
            seq, pos, quat = msg
            try:
                cam_pos, r = camera_pose(cfg, pos, quat)
                img = render_raw(client, intr, cam_pos, r, shadows=cfg.shadows, lighting=light)
                conn.send(("frame", seq, img))
            except Exception:
                conn.send(("error", seq, traceback.format_exc()))
    except (EOFError, OSError, BrokenPipeError):
        pass  # the parent went away
    finally:
        try:
            p.disconnect(physicsClientId=client)
        except Exception:
            pass


class RenderWorker:
    """Renders raw greyscale frames in a second process ("spawn" context).

    ``submit(seq, body_pos, body_quat)`` returns at once; ``collect(seq)``
    blocks until that frame is back and returns it (H, W) uint8, before noise:
    post-process in the caller with its own rng (``HimaxCamera.postprocess``).
    Frames may be submitted ahead and collected in any order. If the worker
    dies or stalls, ``collect`` raises RuntimeError (after at most
    ``timeout_s``). ``close()`` is idempotent; also a context manager.

    ``rows = (r0, r1)`` makes it render only that band of the image
    (``band_intrinsics``): several workers can then share one frame.

    Requests and results travel over one ``multiprocessing.Pipe``, sent from
    the calling thread: a ``multiprocessing.Queue`` hands them to a feeder
    thread, which waits for the GIL while the simulation loop holds it (up to
    the 5 ms switch interval per frame, measured in bench_render.py).

    The "spawn" start method re-imports the parent's ``__main__`` module in
    the child, so a script that starts a worker needs the usual
    ``if __name__ == "__main__":`` guard.
    """

    def __init__(
        self,
        cfg: CameraConfig,
        world_spec: WorldSpec,
        *,
        lighting: Lighting = DEFAULT_LIGHTING,
        timeout_s: float = WORKER_TIMEOUT_S,
        rows: tuple[int, int] | None = None,
    ) -> None:
        self.cfg = cfg
        self.intrinsics = camera_intrinsics(cfg)
        if rows is not None:
            self.intrinsics = band_intrinsics(self.intrinsics, rows)
            rows = (int(rows[0]), int(rows[1]))
        self.rows = rows
        self.timeout_s = float(timeout_s)
        self._closed = True  # until started, so __del__ of a half-built worker is harmless
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(
            target=_worker_main,
            args=(child, cfg.model_dump(), world_spec.model_dump(), astuple(lighting), rows),
            name="gatenav-render",
            daemon=True,
        )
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
    def submit(self, seq: int, body_pos, body_quat) -> None:
        if self._closed:
            raise RuntimeError("render worker is closed")
        seq = int(seq)
        if seq in self._pending or seq in self._done:
            raise ValueError(f"render worker: frame {seq} is already pending")
        self._pending.add(seq)
        try:
            self._conn.send((seq, tuple(map(float, body_pos)), tuple(map(float, body_quat))))
        except (OSError, ValueError) as err:
            self._pending.discard(seq)
            self._proc.join(timeout=1.0)
            raise RuntimeError(
                f"render worker (pid {self._proc.pid}) died (exit code {self._proc.exitcode}) ({err})"
            ) from None

    def collect(self, seq: int, timeout: float | None = None) -> np.ndarray:
        seq = int(seq)
        if seq not in self._done:
            if self._closed:
                raise RuntimeError("render worker is closed")
            if seq not in self._pending:
                raise KeyError(f"render worker: frame {seq} was never submitted")
            self._pump(lambda: seq in self._done, timeout, f"frame {seq}")
        out = self._done.pop(seq)
        if isinstance(out, BaseException):
            raise out
        return out

    # -- internals
    def _handle(self, msg) -> None:
        kind, seq, payload = msg
        if kind == "ready":
            self._ready = True
        elif kind == "fatal":
            raise RuntimeError(f"render worker failed to start:\n{payload}")
        elif kind == "frame":
            self._pending.discard(seq)
            self._done[seq] = payload
        elif kind == "error":
            self._pending.discard(seq)
            self._done[seq] = RuntimeError(f"render worker failed on frame {seq}:\n{payload}")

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
                    f"render worker (pid {self._proc.pid}) died (exit code {self._proc.exitcode}) "
                    f"while waiting for {what}"
                ) from None
            if msg is None:
                if not self._proc.is_alive():
                    raise RuntimeError(
                        f"render worker (pid {self._proc.pid}) died (exit code {self._proc.exitcode}) "
                        f"while waiting for {what}"
                    )
                if remaining <= 0:
                    raise RuntimeError(f"render worker: no {what} within {limit:.1f} s")
                continue
            self._handle(msg)
