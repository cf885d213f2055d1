"""Comparing a rendered "which surface point does each pixel show" image with ray-traced truth.

Per mirror pixel p where our image shows some point Q(p), the *offset* is how far, in pixels,
the truth image shows that same point: the offset d of the truth pixel p + d (within a window)
whose point is closest to Q(p), accepted when it is within one truth pixel's footprint of Q(p);
inf when the truth shows it nowhere near. This is the image-space displacement a viewer sees,
whatever the surface's distance or slant. Two shares come from it, at a tolerance of t pixels:

- **recall**: of the mirror pixels where the truth shows an object, the share where we show a
  point with offset <= t (a pixel where we show nothing, or a wrong point, is a *miss*);
- **precision**: of the mirror pixels where we show an object (where the truth shows one or only
  the background), the share with offset <= t.

Recall misses images we leave out; precision counts images we put where the truth has none (a
wrong point, or a point painted on the background). Showing an object where the mirror shows
only the background is also counted apart as *spurious*, whatever its offset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WINDOW = 8  # pixels searched around each mirror pixel
TOLERANCE_PX = 1.0  # the default tolerance of recall and precision


@dataclass
class MirrorError:
    mask: np.ndarray  # (H, W) bool: mirror pixels where the truth sees an object
    pixels: np.ndarray  # (H, W) float: on ``mask``, the offset (inf: a miss); NaN off the mask
    sky: np.ndarray  # (H, W) bool: mirror pixels where the truth sees only the background
    spurious: np.ndarray  # (H, W) bool: sky pixels where we show an object
    shown: np.ndarray  # (H, W) bool: mirror pixels (``mask`` or ``sky``) where we show an object
    offset: np.ndarray  # (H, W) float: on ``shown``, the offset (inf: the truth shows it nowhere near); NaN off it

    def recall(self, tolerance_px: float = TOLERANCE_PX) -> float:
        """Of the mirror pixels where the truth shows an object, the share we show within the tolerance."""
        return float((self.pixels[self.mask] <= tolerance_px).mean())

    def precision(self, tolerance_px: float = TOLERANCE_PX) -> float:
        """Of the mirror pixels where we show an object, the share the truth shows within the
        tolerance (NaN when we show none)."""
        found = self.offset[self.shown]
        return float((found <= tolerance_px).mean()) if found.size else float("nan")

    def median(self) -> float:
        return float(np.median(self.pixels[self.mask]))

    def misses(self) -> float:
        """Of the mirror pixels where the truth shows an object, the share where we show nothing
        or a point the truth shows nowhere near."""
        return float(np.isinf(self.pixels[self.mask]).mean())

    def spurious_share(self) -> float:
        """Of the mirror pixels that show the background in the truth, the share we fill."""
        return float(self.spurious.sum() / max(self.sky.sum(), 1))


def footprint(truth: np.ndarray) -> np.ndarray:
    """World size of each truth pixel: the larger step to a right or upper neighbour on the
    same surface (NaN neighbours ignored), at least a little above zero."""
    dx = np.linalg.norm(np.diff(truth, axis=1), axis=2)
    dy = np.linalg.norm(np.diff(truth, axis=0), axis=2)
    fx = np.fmin(np.pad(dx, ((0, 0), (0, 1)), constant_values=np.nan), np.pad(dx, ((0, 0), (1, 0)), constant_values=np.nan))
    fy = np.fmin(np.pad(dy, ((0, 1), (0, 0)), constant_values=np.nan), np.pad(dy, ((1, 0), (0, 0)), constant_values=np.nan))
    return np.maximum(np.fmax(fx, fy), 1e-6)


def _offsets(truth_position: np.ndarray, ours_position: np.ndarray, ys: np.ndarray, xs: np.ndarray,
            window: int = WINDOW) -> np.ndarray:
    """(N,) for pixels (ys, xs): how many pixels away the truth shows the point we show there
    (inf: not within ``window`` pixels and one footprint)."""
    foot = footprint(truth_position)
    pad = np.pad(truth_position, ((window, window), (window, window), (0, 0)), constant_values=np.nan)
    fpad = np.pad(foot, window, constant_values=np.nan)
    Q = ours_position[ys, xs]
    best = np.full(len(ys), np.inf)
    best_dist = np.full(len(ys), np.inf)
    best_foot = np.full(len(ys), np.nan)
    for dy in range(-window, window + 1):
        for dx in range(-window, window + 1):
            T = pad[ys + window + dy, xs + window + dx]
            dist = np.linalg.norm(Q - T, axis=1)
            better = dist < best_dist
            best_dist = np.where(better, dist, best_dist)
            best = np.where(better, np.hypot(dx, dy), best)
            best_foot = np.where(better, fpad[ys + window + dy, xs + window + dx], best_foot)
    return np.where(best_dist <= np.nan_to_num(best_foot, nan=0.0), best, np.inf)


def mirror_error(truth_position: np.ndarray, mask: np.ndarray, ours_position: np.ndarray, ours_shown: np.ndarray,
                 sky: np.ndarray | None = None, window: int = WINDOW) -> MirrorError:
    """``truth_position`` (H, W, 3) NaN where nothing; ``mask`` the mirror pixels where the truth
    shows an object; ``ours_position`` (H, W, 3) with ``ours_shown`` (H, W) where it holds a
    point; ``sky`` the mirror pixels where the truth shows the background (none if not given)."""
    sky = np.zeros_like(mask) if sky is None else sky & ~mask
    shown = (mask | sky) & ours_shown
    ys, xs = np.nonzero(shown)
    offset = np.full(mask.shape, np.nan)
    offset[ys, xs] = _offsets(truth_position, ours_position, ys, xs, window)
    pixels = np.full(mask.shape, np.nan)
    pixels[mask] = np.where(shown[mask], offset[mask], np.inf)
    return MirrorError(mask, pixels, sky, sky & ours_shown, shown, offset)


def heat_map(err: MirrorError, scale_px: float = 8.0) -> np.ndarray:
    """(H, W, 3) uint8, row 0 at the top: grey off the mirror, blue (0 px) to red (>= scale_px)
    on it, magenta where a pixel is missed, yellow where an object is shown on the background."""
    h, w = err.mask.shape
    img = np.full((h, w, 3), 48, np.uint8)
    e = err.pixels[err.mask]
    t = np.clip(np.nan_to_num(e, posinf=scale_px) / scale_px, 0, 1)[:, None]
    colour = (1 - t) * np.array([30, 60, 200]) + t * np.array([230, 40, 30])
    colour[np.isinf(e)] = [230, 0, 230]
    img[err.mask] = colour.astype(np.uint8)
    img[err.spurious] = [240, 220, 40]
    return img[::-1]
