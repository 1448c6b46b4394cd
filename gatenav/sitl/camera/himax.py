"""The simulated AI-deck camera (Himax HM01B0): pose, projection, rendering and post-processing.

``HimaxCamera`` ties the camera model (``model``), a renderer (``registry.make_renderer``) and the
post-processing (``postprocess``) to one ``CameraConfig``, one rng and one world.
"""

from __future__ import annotations

import numpy as np

from gatenav.hal.camera_model import project_points
from gatenav.sitl.sensors.config import CameraConfig
from gatenav.sitl.world import WorldSpec

from .model import camera_intrinsics, camera_pose
from .postprocess import blur_vector, postprocess, vignetting_gain, warm_up
from .registry import DEFAULT_RENDERER, make_renderer
from .renderer import Lighting, Renderer, world_lighting
from .worker import WORKER_TIMEOUT_S, RenderWorker


class HimaxCamera:
    """The simulated AI-deck camera: pose, projection, rendering and post-processing.

    ``renderer`` names the renderer (``registry``) that ``make_renderer`` and ``make_worker`` use.
    ``lighting``: None takes the world's light (``world_lighting``); a caller with its own scene light
    (the dataset generator) passes it.
    """

    def __init__(
        self,
        cfg: CameraConfig,
        rng: np.random.Generator,
        world_spec: WorldSpec | None = None,
        lighting: Lighting | None = None,
        renderer: str = DEFAULT_RENDERER,
    ) -> None:
        self.cfg = cfg
        self.rng = rng
        self.world_spec = world_spec
        self.lighting = lighting if lighting is not None else world_lighting(world_spec)
        self.renderer_name = renderer
        self.intrinsics = camera_intrinsics(cfg)
        self._gain = vignetting_gain(cfg)
        if cfg.noise_std_dn > 0 and cfg.read_noise == "table":
            warm_up()

    def pose(self, body_pos, body_quat) -> tuple[np.ndarray, np.ndarray]:
        return camera_pose(self.cfg, body_pos, body_quat)

    def project(self, body_pos, body_quat, points_world) -> tuple[np.ndarray, np.ndarray]:
        cam_pos, r = self.pose(body_pos, body_quat)
        return project_points(self.intrinsics, cam_pos, r, points_world)

    def make_renderer(self, client: int | None = None) -> Renderer:
        """This camera's renderer for its world, with its shadows and light (``client``: see ``Renderer``)."""
        return make_renderer(self.renderer_name, self.world_spec, shadows=self.cfg.shadows, lighting=self.lighting,
                             client=client)

    def render_raw(self, renderer: Renderer, body_pos, body_quat, segmentation: bool = False):
        """Noise-free greyscale (and, if asked, the body-id mask) from a body pose."""
        cam_pos, r = self.pose(body_pos, body_quat)
        return renderer.render(self.intrinsics, cam_pos, r, segmentation=segmentation)

    def postprocess(self, raw_grey: np.ndarray, body_quat=None, body_vel=None, body_omega=None) -> np.ndarray:
        blur = (0.0, 0.0)
        if self.cfg.motion_blur and (body_vel is not None or body_omega is not None):
            blur = blur_vector(self.cfg, self.intrinsics, body_quat, body_vel, body_omega)
        return postprocess(self.cfg, raw_grey, self.rng, self._gain, blur)

    def render(self, renderer: Renderer, body_pos, body_quat, body_vel=None, body_omega=None) -> np.ndarray:
        """The frame the flight software sees: (H, W) uint8."""
        raw = self.render_raw(renderer, body_pos, body_quat)
        return self.postprocess(raw, body_quat, body_vel, body_omega)

    def make_worker(self, timeout_s: float = WORKER_TIMEOUT_S, rows: tuple[int, int] | None = None) -> RenderWorker:
        if self.world_spec is None:
            raise ValueError("HimaxCamera.make_worker needs the world_spec")
        return RenderWorker(self.cfg, self.world_spec, lighting=self.lighting, timeout_s=timeout_s, rows=rows,
                            renderer=self.renderer_name)
