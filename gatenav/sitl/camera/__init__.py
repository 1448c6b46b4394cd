"""The AI-deck's Himax HM01B0 camera in the SITL: model, renderers, post-processing, frame schedule.

One job per module:

* ``model``        ``CameraConfig`` -> intrinsics, mount, ``CameraModel``, pose: thin adapters to
                   ``gatenav.hal.camera_model`` (the conventions are in its docstring and ``model``'s).
* ``renderer``     the renderer interface (``Renderer``), ``Lighting``, the clip planes.
* ``tiny``         ``TinyRenderer`` (PyBullet's software rasteriser) and its matrices, ``render_raw``.
* ``gl``           ``GLRenderer``: OpenGL through moderngl on a headless EGL context (llvmpipe on a
                   CPU, the GPU where there is one), drawing what TinyRenderer draws ~9x faster.
* ``registry``     renderers by name: ``make_renderer(name, world_spec, ...)``, the extension point
                   (how to add one: its docstring).
* ``postprocess``  motion blur, vignetting, read noise.
* ``bands``        an image as horizontal bands drawn by several processes.
* ``himax``        ``HimaxCamera``: config + rng + world -> poses, projections, frames.
* ``worker``       ``RenderWorker``: raw frames drawn in a second process.
* ``aideck``       ``AideckWorker``: the simulated AI-deck in a second process (whole frame, noise, the
                   GAP8's network), ``WorkerNetwork``: its network as the GAP8's detector.
* ``pipeline``     ``CameraPipeline``: frames on the simulated clock (capture, latency, delivery).

Every public name is importable from ``gatenav.sitl.camera``.
"""

from __future__ import annotations

from gatenav.hal.camera_model import CameraModel, CameraMount, in_image, project_points, sensor_window

from .aideck import AideckWorker, WorkerNetwork
from .bands import band_intrinsics, split_rows
from .himax import HimaxCamera
from .model import body_from_camera_rotation, camera_intrinsics, camera_model, camera_mount, camera_pose, crop_offset
from .pipeline import CameraPipeline
from .postprocess import BLUR_DEPTH_M, blur_vector, directional_box_blur, postprocess, vignetting_gain
from .registry import DEFAULT_RENDERER, available_renderers, make_renderer, register_renderer, renderer_class
from .renderer import DEFAULT_LIGHTING, FAR_M, NEAR_M, Lighting, Renderer, rgb_to_grey
from .tiny import TinyRenderer, projection_matrix, render_raw, view_matrix
from .worker import WORKER_TIMEOUT_S, RenderWorker

__all__ = [
    "AideckWorker", "BLUR_DEPTH_M", "CameraModel", "CameraMount", "CameraPipeline", "DEFAULT_LIGHTING", "DEFAULT_RENDERER", "FAR_M",
    "HimaxCamera", "Lighting", "NEAR_M", "RenderWorker", "Renderer", "TinyRenderer", "WORKER_TIMEOUT_S",
    "available_renderers", "band_intrinsics", "blur_vector", "body_from_camera_rotation", "camera_intrinsics",
    "camera_model", "camera_mount", "camera_pose", "crop_offset", "directional_box_blur", "in_image",
    "make_renderer", "postprocess", "project_points", "projection_matrix", "register_renderer", "render_raw",
    "renderer_class", "rgb_to_grey", "sensor_window", "split_rows", "view_matrix", "vignetting_gain",
    "WorkerNetwork",
]
