"""TinyRenderer: PyBullet's software rasteriser, drawing the world in a PyBullet DIRECT client.

``TinyRenderer`` is the ``"tiny"`` renderer (``registry``); ``render_raw(client, ...)`` is its drawing
call on any client, for tests and tools that add their own bodies.

The view and projection matrices reproduce ``project_points`` exactly: TinyRenderer samples pixel
column k at window x = k and image row r at window y = H - 1 - r (row 0 is the top), which
``projection_matrix`` accounts for (verified against the segmentation mask in tests/test_camera.py).
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from gatenav.hal.types import CameraIntrinsics
from gatenav.sitl.world import BuiltWorld, WorldSpec, build_world

from .renderer import DEFAULT_LIGHTING, FAR_M, NEAR_M, Lighting, Renderer, rgb_to_grey

_GL_FROM_CV = np.diag([1.0, -1.0, -1.0])  # OpenGL camera: x right, y up, z backwards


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


class TinyRenderer(Renderer):
    """The world drawn by TinyRenderer in a PyBullet DIRECT client of its own (or in ``client``).

    With ``client=None`` it connects a client, builds ``world_spec`` there (``self.world``, the
    ``BuiltWorld``) and disconnects it on ``close()``. With a ``client`` it draws what that client
    holds (``world_spec`` already built there, or any bodies a test made) and leaves it connected.
    """

    name = "tiny"
    draws_client = True

    def __init__(self, world_spec: WorldSpec | None = None, *, shadows: bool = False,
                 lighting: Lighting = DEFAULT_LIGHTING, client: int | None = None) -> None:
        self.shadows = bool(shadows)
        self.lighting = lighting
        self.world: BuiltWorld | None = None
        self._owns_client = client is None
        self._closed = False
        if client is not None:
            self.client = int(client)
            return
        if world_spec is None:
            raise ValueError("TinyRenderer needs a world_spec to build, or a client to draw")
        self.client = p.connect(p.DIRECT)
        try:
            self.world = build_world(self.client, world_spec)
        except BaseException:
            p.disconnect(physicsClientId=self.client)
            raise

    def render(self, intrinsics: CameraIntrinsics, cam_pos, R_world_from_cam, *, segmentation: bool = False):
        if self._closed:
            raise RuntimeError("renderer is closed")
        return render_raw(self.client, intrinsics, cam_pos, R_world_from_cam, shadows=self.shadows,
                          segmentation=segmentation, lighting=self.lighting)

    def set_gate_poses(self, poses) -> None:
        if self.world is None:  # drawing a client it did not build: the bodies are its owner's to move
            raise RuntimeError("TinyRenderer on a borrowed client cannot move gates; move them in that client")
        for name, pose in poses.items():
            self.world.place_gate(name, *pose)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._owns_client:
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:
                pass
