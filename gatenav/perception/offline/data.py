"""Datasets in memory and batched torch augmentations for training the detectors.

``load_arrays(dirs)`` reads whole datasets (``DatasetReader``) into numpy:
12k images are ~300 MB as uint8, so the training loop indexes tensors
instead of streaming shards. Every shard it will read is checked against its
dataset's manifest (``DatasetReader.check``: size and sha256) before any is
loaded, so a damaged or rewritten shard stops training before the first epoch
with a ``DatasetError`` naming it. ``TorchAugmenter`` is the paper's augmentation
set applied to a whole batch at once (the per-sample numpy ``Augmenter`` costs
more than a Frontnet step on this CPU): horizontal flip with TL<->TR,
BL<->BR relabelling, one affine warp (rotation, scale-increase, shift; corners
leaving the image become not visible), random erasing (corners under it
become not visible), gamma/exposure, vignetting, blur and read/row noise
(the Himax look). Labels move exactly as the pixels.

``TorchAugmentConfig()`` (preset "flight") adds what the camera sees in flight (issue 13):
motion blur from the drone's own rates and velocity over the exposure (``blur_px``: the
formula of ``sitl.camera.postprocess.blur_vector``), exposure/gain drift that clips at
white, read noise up to ~25 DN with shot noise and the Himax column pattern.
``TorchAugmentConfig.preset("basic")`` is the earlier set without them. Every draw comes
from the generator handed in, on x's device, so a GPU run augments on the GPU.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .augment import FLIP_ORDER, vignette_gain
from .datasets.format import STATE_SELF_HIDDEN, DatasetReader, visible_or_self_hidden
from .datasets.spec import DatasetError

FIELDS = ("image", "corners", "visible", "gate_present")


def load_arrays(dirs, limit: int | None = None, extra: tuple[str, ...] = (),
                self_hidden_visible: bool = False, optional: tuple[str, ...] = (),
                self_hidden_min_visible: int = 0) -> dict[str, np.ndarray]:
    """Concatenate image, corners, visible, gate_present (and the ``extra`` arrays) of one or more dataset
    directories.

    The shards that hold the first ``limit`` samples (all without one) are verified first.
    ``self_hidden_visible``: ``visible`` also holds the self-hidden corners (``corner_state`` 5,
    ``datasets/labels.py``), the target of a head that reports what a four-corner controller can use; a
    dataset made before that state existed is refused (it has them as hidden); ``self_hidden_min_visible``:
    only on views with at least that many visible corners (``format.visible_or_self_hidden``). ``optional``: label arrays
    loaded only when every directory's manifest lists them (``other_gate_pixels``: datasets made since
    2026-12-24), else left out of the result."""
    if isinstance(dirs, (str, os.PathLike)):
        dirs = [dirs]
    plan: list[tuple[DatasetReader, list[int]]] = []  # (reader, its shards to read), by the manifests' counts
    n = 0
    for d in dirs:
        if limit is not None and n >= limit:
            break
        reader = DatasetReader(d)
        if self_hidden_visible and str(STATE_SELF_HIDDEN) not in reader.manifest.get("labels", {}).get("corner_state", {}):
            raise DatasetError(f"dataset error: {d} was made before self-hidden corners had their own corner_state "
                               f"({STATE_SELF_HIDDEN}); run the command that made it again (same seed, same images) "
                               "to count them as visible")
        idx = []
        for i, sh in enumerate(reader.shards):
            if limit is not None and n >= limit:
                break
            idx.append(i)
            n += int(sh["n"])
        plan.append((reader, idx))
    for reader, idx in plan:
        reader.check(idx)
    have = [k for k in optional if all(k in r.manifest.get("labels", {}) for r, _ in plan)]
    fields = FIELDS + tuple(dict.fromkeys(k for k in (*extra, *have) if k not in FIELDS))
    if self_hidden_visible and "corner_state" not in fields:
        fields += ("corner_state",)
    parts = {k: [] for k in fields}
    n = 0
    for reader, idx in plan:
        for i in idx:
            a = reader.load_shard(i)
            for k in fields:
                parts[k].append(a[k])
            n += len(a["image"])
    if not n:
        raise DatasetError(f"dataset error: no samples in {', '.join(map(str, dirs))}")
    out = {k: np.concatenate(v) for k, v in parts.items()}
    if limit is not None:
        out = {k: v[:limit] for k, v in out.items()}
    out["corners"] = np.nan_to_num(out["corners"].astype(np.float32), nan=0.0)
    if self_hidden_visible:
        out["visible"] = visible_or_self_hidden(out["visible"], out["corner_state"], self_hidden_min_visible)
        if "corner_state" not in extra:
            del out["corner_state"]
    return out


def to_tensors(arrays: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {
        "image": torch.from_numpy(np.ascontiguousarray(arrays["image"], dtype=np.uint8)),
        "corners": torch.from_numpy(np.asarray(arrays["corners"], dtype=np.float32)),
        "visible": torch.from_numpy(np.asarray(arrays["visible"], dtype=bool)),
        "gate_present": torch.from_numpy(np.asarray(arrays["gate_present"], dtype=bool)),
    }


def images_to_input(images: torch.Tensor | np.ndarray) -> torch.Tensor:
    """uint8 (B, H, W) -> float32 (B, 1, H, W) in [0, 1], the networks' input."""
    t = torch.as_tensor(images)
    return t.to(torch.float32).unsqueeze(1) / 255.0


PRESETS = ("flight", "basic")


@dataclass(frozen=True)
class TorchAugmentConfig:
    p_flip: float = 0.5
    p_affine: float = 0.5
    max_rotate_deg: float = 10.0
    max_zoom: float = 1.25
    max_shift_px: float = 8.0
    p_erase: float = 0.15
    p_gamma: float = 0.6
    gamma: tuple[float, float] = (0.7, 1.4)
    exposure: tuple[float, float] = (0.7, 1.3)
    p_vignette: float = 0.5
    max_vignette: float = 0.4
    p_blur: float = 0.3
    p_noise: float = 0.7
    max_noise_dn: float = 6.0
    max_row_noise_dn: float = 2.0
    # --- flight effects (issue 13); off: the "basic" preset, the draws of the set before them
    flight_effects: bool = True
    p_motion: float = 0.4
    # body rates (rad/s, FLU: roll, pitch, yaw), uniform: a Crazyflie turning and braking (issue 13's figures)
    max_roll_rate: float = 2.0
    max_pitch_rate: float = 2.0
    max_yaw_rate: float = 3.0
    # m/s, random direction, uniform speed: control max_speed_mps 1 m/s per axis (firmware PID_POS_VEL_*_MAX)
    max_speed: float = 1.5
    # the scene's depth: the datasets' gate distance_m; log-uniform, as the image motion goes with 1/d
    depth_m: tuple[float, float] = (0.5, 4.0)
    # HM01B0 auto-exposure, log-uniform about the SITL's 10 ms (sensors/config.py exposure_s), up to ~the
    # 33 ms frame period at 30 fps (a dim room). Blur lengths with these defaults (200k draws): median 3.9 px,
    # p90 9.6, p95 11.6, p99 15.0, max ~29; 16% of blurred images >= 8 px, 4% >= 12 px (evaluation: 8, 12)
    exposure_s: tuple[float, float] = (0.005, 0.03)
    # taps along the blur segment: one per pixel of the longest blur of the batch (as directional_box_blur);
    # cheap (they only fill a kernel), the cap only guards against a config with huge rates
    max_motion_taps: int = 64
    # auto-exposure lagging a change of light (a window, a lamp): log-uniform gain, clipping at white;
    # x0.3..x1.7 is issue 13's range, about the basic set's x0.7..1.3 exposure
    p_gain: float = 0.5
    gain: tuple[float, float] = (0.3, 1.7)
    # read noise std (DN), log-uniform so most draws stay mild (median 3.5 DN; the SITL's noise_std_dn: 3);
    # the 25 DN tail (issue 13's figure) is a dim room at high analogue gain
    read_noise_dn: tuple[float, float] = (0.5, 25.0)
    # shot noise std at full scale (255 DN), uniform 0..this: ~1000 e- full well at 8 bit (our estimate;
    # the HM01B0 datasheet gives none); the variance scales with the signal
    max_shot_noise_dn: float = 8.0
    # per-column offsets fixed down the frame (column-parallel readout), std uniform 0..this: issue 13's
    # figure, our estimate (no datasheet value), beside himax_look's 2 DN rows
    max_col_noise_dn: float = 3.0

    @classmethod
    def preset(cls, name: str) -> "TorchAugmentConfig":
        """"flight" (the default: with the camera's flight effects) or "basic" (the set before them)."""
        if name not in PRESETS:
            raise ValueError(f"augment preset must be one of {', '.join(PRESETS)}, got {name!r}")
        return cls(flight_effects=name == "flight")


@dataclass(frozen=True)
class BlurCamera:
    """What the image motion needs of the camera: output intrinsics, R_body_from_cam, mount (m, FLU)."""

    fx: float
    fy: float
    r_bc: tuple  # 3x3 rows
    mount_m: tuple[float, float, float]

    @classmethod
    def from_config(cls, cfg=None) -> "BlurCamera":
        # the simulated Himax (its 160x160 crop by default: the networks' input), so the augmentation blurs
        # as the SITL does; through gatenav.hal as sitl.camera.model does, since importing sitl.camera loads
        # pybullet (tests/test_flight_augment.py checks the two agree)
        from gatenav.hal.camera_model import body_from_camera_rotation, sensor_window
        from gatenav.sitl.sensors.config import CameraConfig

        cfg = CameraConfig() if cfg is None else cfg
        k = sensor_window(cfg.sensor_size, cfg.focal_px, None if cfg.output == "full" else cfg.crop_size)[0]
        r = body_from_camera_rotation(cfg.mount_pitch_up_deg)
        return cls(float(k.fx), float(k.fy), tuple(map(tuple, r.tolist())), tuple(map(float, cfg.mount_position_m)))


def blur_px(cam: BlurCamera, omega_b: torch.Tensor, vel_b: torch.Tensor, depth_m: torch.Tensor,
            exposure_s: torch.Tensor) -> torch.Tensor:
    """(n, 2) image motion (du, dv) in px over the exposure at the image centre, batched.

    ``omega_b`` (n, 3) body rates, ``vel_b`` (n, 3) body-frame velocity: ``blur_vector``'s formula
    (u' = -fx (w_y + v_x / d), v' = fy (w_x - v_y / d) in the camera frame, the mount's lever arm
    included), with the velocity already in the body frame."""
    r_bc = torch.tensor(cam.r_bc, dtype=omega_b.dtype, device=omega_b.device)
    mount = torch.tensor(cam.mount_m, dtype=omega_b.dtype, device=omega_b.device).expand_as(omega_b)
    w_c = omega_b @ r_bc  # rows: R_bc^T w
    v_c = (vel_b + torch.linalg.cross(omega_b, mount)) @ r_bc
    du = -cam.fx * (w_c[:, 1] + v_c[:, 0] / depth_m)
    dv = cam.fy * (w_c[:, 0] - v_c[:, 1] / depth_m)
    return torch.stack([du, dv], -1) * exposure_s[:, None]


def _fft_size(n: int) -> int:
    """The least 2^a 3^b 5^c >= n: pocketfft is several times slower on sizes with a large prime factor."""
    while True:
        m = n
        for p in (2, 3, 5):
            while m % p == 0:
                m //= p
        if m == 1:
            return n
        n += 1


def directional_blur(x: torch.Tensor, d: torch.Tensor, taps: int) -> torch.Tensor:
    """Mean of x (n, 1, H, W) shifted along the centred segment [-0.5, 0.5] * d (n, 2 px), edges clamped.

    Centred, so a point's label is its mid-exposure position: labels stay as they are. The taps are
    bilinear splats of one kernel per sample, applied as one FFT convolution of the edge-padded batch:
    the same as averaging bilinear shifted copies (to ~6e-6), ~30x cheaper on a CPU than a grid_sample
    per tap (26 images, 12 taps, one thread: 8 ms against 270 ms)."""
    n, _, h, w = x.shape
    r = int(math.ceil(0.5 * float(d.abs().max()))) + 1  # the kernel's reach, so the FFT's wrap stays in the pad
    hp, wp = _fft_size(h + 2 * r), _fft_size(w + 2 * r)
    t = torch.linspace(-0.5, 0.5, taps, device=x.device, dtype=x.dtype)
    # the pixel at p integrates the scene at p - shift (directional_box_blur): a kernel tap at +shift
    pos = t[None, :, None] * d[:, None, :]  # (n, K, 2) px
    base = pos.floor()
    frac = pos - base
    kern = torch.zeros(n, hp * wp, device=x.device, dtype=x.dtype)
    for ox in (0, 1):
        for oy in (0, 1):
            wgt = (frac[..., 0] if ox else 1 - frac[..., 0]) * (frac[..., 1] if oy else 1 - frac[..., 1])
            iu = (base[..., 0].long() + ox) % wp
            iv = (base[..., 1].long() + oy) % hp
            kern.scatter_add_(1, iv * wp + iu, wgt / taps)
    xp = F.pad(x, (r, wp - w - r, r, hp - h - r), mode="replicate")[:, 0]
    spec = torch.fft.rfft2(xp) * torch.fft.rfft2(kern.view(n, hp, wp))
    out = torch.fft.irfft2(spec, s=(hp, wp))
    return out[:, None, r:r + h, r:r + w]


def _loguniform(u: torch.Tensor, lo_hi: tuple[float, float]) -> torch.Tensor:
    lo, hi = math.log(lo_hi[0]), math.log(lo_hi[1])
    return torch.exp(lo + u * (hi - lo))


class TorchAugmenter:
    """``aug(x, corners, visible, generator) -> (x, corners, visible)`` on a batch; x float (B, 1, H, W) in [0, 1]."""

    def __init__(self, config: TorchAugmentConfig = TorchAugmentConfig(), camera: BlurCamera | None = None) -> None:
        self.c = config
        self._vig = None
        self.camera = camera if camera is not None or not config.flight_effects else BlurCamera.from_config()

    def draw_motion(self, n: int, g: torch.Generator, device) -> torch.Tensor:
        """(n, 2) blur vectors (px) of n random flight states (rates, velocity, depth, exposure)."""
        c = self.c

        def rand(*shape):
            return torch.rand(shape, generator=g, device=device)

        rate_max = torch.tensor([c.max_roll_rate, c.max_pitch_rate, c.max_yaw_rate], device=device)
        omega = (rand(n, 3) * 2 - 1) * rate_max
        direction = torch.randn((n, 3), generator=g, device=device)
        vel = direction / direction.norm(dim=1, keepdim=True).clamp_min(1e-6) * (rand(n, 1) * c.max_speed)
        depth = _loguniform(rand(n), c.depth_m)
        exposure = _loguniform(rand(n), c.exposure_s)
        return blur_px(self.camera, omega, vel, depth, exposure)

    def __call__(self, x: torch.Tensor, corners: torch.Tensor, visible: torch.Tensor, g: torch.Generator):
        c = self.c
        b, _, h, w = x.shape
        x, corners, visible = x.clone(), corners.clone(), visible.clone()

        dev = x.device

        def rand(*shape):
            return torch.rand(shape, generator=g, device=dev)

        def loguniform(n, lo_hi):
            return _loguniform(rand(n), lo_hi)

        # flip
        f = rand(b) < c.p_flip
        if f.any():
            x[f] = x[f].flip(-1)
            cf = corners[f][:, FLIP_ORDER]
            cf[..., 0] = (w - 1) - cf[..., 0]
            corners[f] = cf
            visible[f] = visible[f][:, FLIP_ORDER]
        # affine: p_out = R p_in + t about the centre (pixel coordinates)
        a = rand(b) < c.p_affine
        if a.any():
            n = int(a.sum())
            ang = (rand(n) * 2 - 1) * math.radians(c.max_rotate_deg)
            s = 1 + rand(n) * (c.max_zoom - 1)
            shift = (rand(n, 2) * 2 - 1) * c.max_shift_px
            cos, sin = torch.cos(ang) * s, torch.sin(ang) * s
            R = torch.stack([torch.stack([cos, sin], -1), torch.stack([-sin, cos], -1)], -2)  # (n, 2, 2)
            ctr = torch.tensor([(w - 1) / 2, (h - 1) / 2], device=dev)
            t = ctr - (R @ ctr) + shift
            Ri = torch.linalg.inv(R)
            half = torch.tensor([w / 2, h / 2], device=dev)
            # normalised (align_corners=False): p = half * xn + ctr
            # p_in = Ri (p_out - t); xn_in = (p_in - ctr) / half with p_out = half * xn_out + ctr
            A = Ri * half[None, None, :] / half[None, :, None]
            bvec = ((Ri @ (ctr - t).unsqueeze(-1)).squeeze(-1) - ctr) / half
            theta = torch.cat([A, bvec.unsqueeze(-1)], dim=2)
            grid = F.affine_grid(theta, (n, 1, h, w), align_corners=False)
            x[a] = F.grid_sample(x[a], grid, mode="bilinear", padding_mode="border", align_corners=False)
            moved = corners[a] @ R.transpose(1, 2) + t[:, None, :]
            corners[a] = moved
            inside = (moved[..., 0] >= -0.5) & (moved[..., 0] < w - 0.5) & (moved[..., 1] >= -0.5) & (moved[..., 1] < h - 0.5)
            visible[a] = visible[a] & inside
        # erase
        e = torch.nonzero(rand(b) < c.p_erase).flatten().tolist()
        for i in e:
            area = (0.02 + 0.13 * float(rand(1))) * h * w
            aspect = math.exp(math.log(0.3) + float(rand(1)) * (math.log(3.3) - math.log(0.3)))
            bw = int(min(w, max(1, round(math.sqrt(area * aspect)))))
            bh = int(min(h, max(1, round(math.sqrt(area / aspect)))))
            u0 = int(float(rand(1)) * (w - bw + 1))
            v0 = int(float(rand(1)) * (h - bh + 1))
            x[i, :, v0:v0 + bh, u0:u0 + bw] = rand(1, bh, bw)
            iu, iv = corners[i, :, 0].round(), corners[i, :, 1].round()
            under = (iu >= u0) & (iu < u0 + bw) & (iv >= v0) & (iv < v0 + bh)
            visible[i] &= ~under
        # photometric: the camera, in the order light meets it (motion over the exposure, gain, optics, sensor)
        if c.flight_effects:
            mb = rand(b) < c.p_motion
            if mb.any():
                d = self.draw_motion(int(mb.sum()), g, dev)
                taps = int(min(c.max_motion_taps, math.ceil(float(d.norm(dim=1).max())) + 1))
                if taps > 1:
                    x[mb] = directional_blur(x[mb], d, taps)
            # the whole batch in place (gain 1 off the coin; x <= 1 already): no gather/scatter of the images
            gain = torch.where(rand(b) < c.p_gain, loguniform(b, c.gain), torch.ones((), device=dev))
            x.mul_(gain[:, None, None, None]).clamp_(max=1.0)
        gm = rand(b) < c.p_gamma
        if gm.any():
            n = int(gm.sum())
            gam = c.gamma[0] + rand(n) * (c.gamma[1] - c.gamma[0])
            exp = c.exposure[0] + rand(n) * (c.exposure[1] - c.exposure[0])
            x[gm] = (x[gm] * exp[:, None, None, None]).clamp(0, 1) ** gam[:, None, None, None]
        vg = rand(b) < c.p_vignette
        if vg.any():
            if self._vig is None or self._vig.shape != (h, w):
                self._vig = torch.from_numpy(1.0 - vignette_gain((h, w), 1.0))
            self._vig = self._vig.to(dev)
            st = rand(int(vg.sum())) * c.max_vignette
            x[vg] = x[vg] * (1 - st[:, None, None, None] * self._vig)
        bl = rand(b) < c.p_blur
        if bl.any():
            sig = 0.4 + rand(1) * 0.8
            k1 = torch.exp(-0.5 * (torch.arange(-2, 3, dtype=torch.float32, device=dev) / sig) ** 2)
            k1 = k1 / k1.sum()
            xb = F.conv2d(F.pad(x[bl], (2, 2, 0, 0), mode="replicate"), k1.view(1, 1, 1, 5))
            x[bl] = F.conv2d(F.pad(xb, (0, 0, 2, 2), mode="replicate"), k1.view(1, 1, 5, 1))
        nz = rand(b) < c.p_noise
        if nz.any():
            n = int(nz.sum())

            def randn(*shape):
                return torch.randn(shape, generator=g, device=dev)

            if c.flight_effects:
                std = loguniform(n, c.read_noise_dn) / 255.0
            else:
                std = rand(n) * c.max_noise_dn / 255.0
            row = rand(n) * c.max_row_noise_dn / 255.0
            xn = x[nz]
            if c.flight_effects:
                # shot noise: variance k * signal, k from its std at full scale (in [0, 1] units: s_fs^2)
                shot = rand(n) * c.max_shot_noise_dn / 255.0
                std = (std[:, None, None, None] ** 2 + shot[:, None, None, None] ** 2 * xn.clamp(0, 1)).sqrt()
            else:
                std = std[:, None, None, None]
            noise = randn(n, 1, h, w) * std
            noise = noise + randn(n, 1, h, 1) * row[:, None, None, None]
            if c.flight_effects:
                col = rand(n) * c.max_col_noise_dn / 255.0
                noise = noise + randn(n, 1, 1, w) * col[:, None, None, None]
            x[nz] = xn + noise
        return x.clamp_(0, 1), corners, visible
