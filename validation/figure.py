"""Composing labelled figures and writing videos with Blender itself (gpu + blf + ffmpeg):
no imaging library needed."""

from __future__ import annotations

from pathlib import Path

import numpy as np

LABEL_HEIGHT = 34


def to_srgb8(linear_rgba: np.ndarray) -> np.ndarray:
    """(H, W, 4) linear float, row 0 at the bottom -> (H, W, 3) uint8 sRGB, row 0 at the top."""
    x = np.clip(linear_rgba[::-1, :, :3], 0.0, 1.0)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.maximum(x, 0.0031308), 1 / 2.4) - 0.055)
    return (srgb * 255 + 0.5).astype(np.uint8)


def draw_2d(width: int, height: int, draw, background=(0.08, 0.08, 0.08, 1.0)) -> np.ndarray:
    """Run ``draw()`` with pixel coordinates (origin bottom left) into an offscreen image:
    (height, width, 3) uint8, row 0 at the top."""
    import gpu
    from mathutils import Matrix

    from addon.blender.gpu.context import ensure_gpu

    ensure_gpu()
    off = gpu.types.GPUOffScreen(width, height, format="RGBA8")
    try:
        with off.bind():
            fb = gpu.state.active_framebuffer_get()
            fb.clear(color=background)
            with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
                gpu.matrix.load_identity()
                gpu.matrix.load_projection_matrix(
                    Matrix(((2 / width, 0, 0, -1), (0, 2 / height, 0, -1), (0, 0, 1, 0), (0, 0, 0, 1))))
                draw()
            out = np.empty(width * height * 4, np.float32)
            fb.read_color(0, 0, width, height, 4, 0, "FLOAT", data=gpu.types.Buffer("FLOAT", out.size, out))
    finally:
        off.free()
    return (np.clip(out.reshape(height, width, 4)[::-1, :, :3], 0, 1) * 255 + 0.5).astype(np.uint8)


def text(words: str, x: float, y: float, size: int, colour=(0.95, 0.95, 0.95)):
    """Text at pixel (x, y) inside draw_2d."""
    import blf

    blf.size(0, size)
    blf.color(0, *colour, 1.0)
    blf.position(0, x, y, 0)
    blf.draw(0, words)


def compose(grid: list[list[np.ndarray]], labels: list[list[str]], title: str = "") -> np.ndarray:
    """Panels (H, W, 3 uint8, row 0 at the top, all the same size) in rows, each with its
    label above it, and a title line: (H', W', 3) uint8."""
    import gpu
    from gpu_extras.presets import draw_texture_2d

    ph, pw = grid[0][0].shape[:2]
    rows, cols = len(grid), max(len(r) for r in grid)
    top = LABEL_HEIGHT if title else 0
    W, H = cols * pw, top + rows * (ph + LABEL_HEIGHT)

    def draw():
        for r, row in enumerate(grid):
            for c, panel in enumerate(row):
                rgba = np.concatenate([panel[::-1], np.full(panel.shape[:2] + (1,), 255, np.uint8)], axis=2)
                data = (rgba.astype(np.float32) / 255).ravel()
                tex = gpu.types.GPUTexture((pw, ph), format="RGBA32F", data=gpu.types.Buffer("FLOAT", data.size, data))
                y = H - top - (r + 1) * (ph + LABEL_HEIGHT)
                draw_texture_2d(tex, (c * pw, y), pw, ph)
                text(labels[r][c], c * pw + 10, y + ph + 10, 17)
        if title:
            text(title, 10, H - top + 9, 19)

    return draw_2d(W, H, draw)


def write_video(frames: list[Path], path: Path, fps: int = 12) -> bool:
    """An H.264 MP4 of PNG frames through Blender's sequencer; False where this Blender has no
    ffmpeg (the PNG frames stay either way)."""
    import bpy

    if not frames or not bpy.app.build_options.codec_ffmpeg:
        return False
    from addon.blender.versions import with_media_type
    from addon.core.png import read_png_size

    w, h = read_png_size(frames[0])
    scene = bpy.data.scenes.new("reflmorph_video")
    try:
        editor = scene.sequence_editor_create()
        strips = editor.strips if hasattr(editor, "strips") else editor.sequences  # 4.2: sequences
        strip = strips.new_image(name="frames", filepath=str(frames[0]), channel=1, frame_start=1)
        for f in frames[1:]:
            strip.elements.append(f.name)
        r = scene.render
        r.resolution_x, r.resolution_y, r.resolution_percentage = w, h, 100
        r.fps = fps
        scene.frame_start, scene.frame_end = 1, len(frames)
        for attr, value in with_media_type(r.image_settings, "VIDEO", [("file_format", "FFMPEG")]):
            setattr(r.image_settings, attr, value)
        r.ffmpeg.format, r.ffmpeg.codec = "MPEG4", "H264"
        r.filepath = str(path)
        bpy.ops.render.render(animation=True, scene=scene.name)
    finally:
        bpy.data.scenes.remove(scene)
    return path.exists()
