"""Camera images from Blender renders: lens distortion by cv2.remap and sensor noise; aligned depth.

Blender renders a pinhole view wide enough to cover the distorted image (``Intrinsics.covering_pinhole``);
``distortion_remap`` turns it into what the distorted camera sees, then lens vignetting (-25% in the
corners) and sensor noise are applied. Noise: Poisson-like shot noise
(variance 0.6 * DN) plus Gaussian read noise (2 DN), seeded per frame. Depth PNGs are 16-bit
millimetres (0 = no measurement), as an Intel RealSense D435i writes them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..camera import Intrinsics
from ..fileio import atomic_path
from ..progress import check_cancel
from ..render.raycast import MeshScene

SHOT_GAIN_DN = 0.6
READ_NOISE_DN = 2.0
DISTORTION_NOTE = "rendered as Intrinsics.covering_pinhole(), then cv2.remap with Intrinsics.distortion_remap"
NOISE_NOTE = (
    f"vignetting (-25% in the corners), shot noise (variance {SHOT_GAIN_DN} x DN), "
    f"read noise {READ_NOISE_DN} DN"
)


def render_camera_frames(
    meshes,
    intr: Intrinsics,
    poses,
    out_paths,
    tmp_dir: Path,
    seed: int,
    engine: str = "workbench",
    samples: int = 5,
    lights=(),
    ambient: float = 0.3,
    exposure: float = 0.0,
    view_meshes=None,
    progress=None,
    cancelled=None,
    post=None,
    jpeg_quality: int | None = None,
    materials=None,
    render_views=None,
) -> dict:
    """Render with Blender (``render_views``: ``BlenderTools.render_views``), distort, add noise, write
    8-bit PNGs. Returns render info.

    ``post(i, img)``: applied to each pinhole render (float32 BGR 0..255) before the distortion remap
    (motion blur, exposure); ``jpeg_quality``: JPEG-compress each frame at that quality after the noise
    (the file stays PNG, holding the JPEG's decoded pixels)."""
    import cv2

    from ..errors import InputError
    from .scene import MATERIALS

    if render_views is None:
        raise InputError("the synthetic camera frames render with Blender: no Blender renderer was given")
    pin = intr.covering_pinhole()
    tmp_dir.mkdir(parents=True, exist_ok=True)
    raw = [tmp_dir / f"raw_{i:05d}.png" for i in range(len(poses))]
    render_views(
        meshes,
        pin,
        poses,
        raw,
        engine=engine,
        samples=samples,
        materials=MATERIALS if materials is None else materials,
        lights=lights,
        ambient=ambient,
        exposure=exposure,
        seed=seed,
        view_meshes=view_meshes,
        progress=progress,
        cancelled=cancelled,
    )
    check_cancel(cancelled)  # render_views stops early when cancelled
    mx, my = intr.distortion_remap(pin)
    vignette = vignetting(intr)[..., None]
    for i, (src, dst) in enumerate(zip(raw, out_paths, strict=True)):
        img = cv2.imread(str(src), cv2.IMREAD_COLOR)
        if img is None:
            raise RuntimeError(f"Blender did not write {src}")
        if post is not None:
            img = np.clip(post(i, img.astype(np.float32)), 0, 255).astype(np.uint8)
        img = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE) * vignette
        img = add_sensor_noise(img, np.random.default_rng([seed, i, 17]))
        if jpeg_quality is not None:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
            img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        write_png(dst, img)
        src.unlink()
    return {"engine": engine, "samples": samples, "render_intrinsics_pinhole": _pin_dict(pin)}


def vignetting(intr: Intrinsics, strength: float = 0.25) -> np.ndarray:
    """(H, W) relative illumination: 1 on the axis, cos^4-like fall-off to 1 - strength in the corners."""
    r2 = ((intr.pixel_grid() - [intr.cx, intr.cy]) ** 2).sum(1) / (intr.cx**2 + intr.cy**2)
    return (1.0 - strength * r2).reshape(intr.height, intr.width).astype(np.float32)


def add_sensor_noise(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    x = img.astype(np.float32)
    sigma = np.sqrt(SHOT_GAIN_DN * x + READ_NOISE_DN**2)
    return np.clip(np.rint(x + rng.standard_normal(x.shape).astype(np.float32) * sigma), 0, 255).astype(
        np.uint8
    )


def write_png(path, img: np.ndarray) -> None:
    import cv2

    with atomic_path(path, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise OSError(f"cannot write {path}")


def camera_rays(intr: Intrinsics) -> np.ndarray:
    """(H*W, 3) unit rays in the camera frame through every (distorted) pixel centre, row-major."""
    return intr.rays(intr.pixel_grid())


def depth_image(scene: MeshScene, intr: Intrinsics, T_wc: np.ndarray, rays_cam: np.ndarray) -> np.ndarray:
    """(H, W) z-depth in metres of the distorted camera (0 where nothing is hit)."""
    d_world = rays_cam @ T_wc[:3, :3].T
    t, face = scene.cast(np.broadcast_to(T_wc[:3, 3], d_world.shape), d_world)
    z = np.where(face >= 0, t * rays_cam[:, 2], 0.0)
    return z.reshape(intr.height, intr.width)


def depth_png_mm(
    z_m: np.ndarray,
    rng: np.random.Generator,
    max_range_m: float = 8.0,
    noise_per_m2: float = 0.0025,
    min_range_m: float = 0.2,
) -> np.ndarray:
    """Depth sensor reading: z + N(0, (noise_per_m2 * z^2) m), 0 outside [min, max] range, uint16 mm."""
    valid = (z_m >= min_range_m) & (z_m <= max_range_m)
    noisy = z_m + rng.standard_normal(z_m.shape) * noise_per_m2 * z_m**2
    return np.where(valid, np.rint(noisy * 1000.0), 0).clip(0, 65535).astype(np.uint16)


def _pin_dict(p: Intrinsics) -> dict:
    return {"width": p.width, "height": p.height, "fx": p.fx, "fy": p.fy, "cx": p.cx, "cy": p.cy}
