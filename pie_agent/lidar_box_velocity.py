"""Each detected box's velocity measured from two LiDAR sweeps - not in the paper, off by default
(``PIEConfig.dense_velocity_lidar_search_m`` > 0, the search's half-width).

The dense head regresses a velocity per box from the BEV feature, and it regresses towards the mean: stopped
vehicles come out at ~1.4 m/s, those above 10 m/s ~2.6 m/s too slow (docs/learning_bench.md, "The others'
velocity"). The self-scoring rule then sees a stopped lead drive away. The features already hold what is needed to
measure it instead: the current histogram and that of ``n`` frames (0.5 s each) earlier, moved into the current
ego frame (:func:`pie_agent.features.previous_lidar_histogram`), so a box's returns, slid back along its heading
by the distance it drove, land on its earlier returns. Per box this module cross-correlates the current returns
inside the box (plus a margin) with the blurred earlier histogram at shifts ``s`` along the heading,

    score(s) = sum_p  current(p) * earlier(p - s * h),   p on a box-aligned sample grid, h = (cos, sin)(heading),

searching ``s`` within ``search_m`` of the network's own displacement (its velocity along the heading times the
interval: the network is the prior, the LiDAR the measurement), takes the best shift to a fraction of a step by a
parabola through its neighbours, and returns ``s / interval * h``. A box with too few current returns, or none that
meet an earlier one anywhere in the window, keeps the network's velocity.

What it cannot see: motion across the heading (the search is 1-D), and acceleration - the shift is the mean over
the interval, so a lead braking at 3 m/s^2 over 1 s reads ~1.5 m/s fast. With
``PIEConfig.dense_velocity_lidar_refine_frames_back`` (e.g. 1, the frame 0.5 s back, beside the 1 s one) the model
measures a second time over the shorter interval, searched within ``REFINE_SEARCH_M`` of the first: half the lag
(bench/velocity_error.py: matched vehicles 1.27 -> 1.10 m/s, route leads 1.31 -> 1.00 at threshold 0.3, session 28).
Solving both shifts for a constant acceleration instead amplifies their noise (1.35 m/s).
A vehicle's long side slid along itself matches at many shifts; its front or rear face makes the peak.

Grid convention of the histograms: (B, 1, R, R), rows = x bins, columns = y bins, both over [-radius, radius).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F

Tensor = torch.Tensor
SEARCH_M = 5.0  # metres each side of the network's displacement (a 5 m/s error over 1 s)
STEP_M = 0.25  # metres between tried shifts: half a 0.5 m cell at 256 cells over 128 m
MARGIN_M = 0.5  # metres around the box: a predicted box is off by about that
SAMPLES = (32, 16)  # box-aligned sample grid (along, across): <= 0.45 m along a 14 m bus
BLUR_CELLS = 1.0  # sigma of the Gaussian on the earlier histogram, so a sub-cell shift still overlaps
MIN_RETURNS = 1.0  # cells' worth of current returns inside the box below which the network's velocity is kept
REFINE_SEARCH_M = 2.0  # metres each side of the first measurement's displacement over the shorter refine interval


def blur(histogram: Tensor, sigma_cells: float = BLUR_CELLS) -> Tensor:
    """(B, 1, R, R) -> the same, smoothed by a separable Gaussian of ``sigma_cells`` (0: unchanged)."""
    if sigma_cells <= 0:
        return histogram
    half = max(1, int(math.ceil(3 * sigma_cells)))
    taps = torch.arange(-half, half + 1, dtype=histogram.dtype, device=histogram.device)
    kernel = torch.exp(-0.5 * (taps / sigma_cells) ** 2)
    kernel = kernel / kernel.sum()
    out = F.conv2d(histogram, kernel.view(1, 1, -1, 1), padding=(half, 0))
    return F.conv2d(out, kernel.view(1, 1, 1, -1), padding=(0, half))


def _sample(histogram: Tensor, x: Tensor, y: Tensor, radius: float) -> Tensor:
    """(B, 1, R, R) histogram at ego-frame points x, y (B, N, P) -> (B, N, P), bilinear, zero outside."""
    b, n, p = x.shape
    grid = torch.stack([y / radius, x / radius], dim=-1).view(b, n * p, 1, 2)  # grid_sample: (column, row)
    values = F.grid_sample(histogram, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return values.view(b, n, p)


def box_sample_grid(states: Tensor, margin_m: float = MARGIN_M, samples=SAMPLES):
    """(B, N, 5) boxes x, y, heading, length, width -> ego-frame points x, y (B, N, P = along x across) on a grid
    covering each box plus ``margin_m``, the heading's unit vector (B, N, 2), and each sample's area (B, N) m^2."""
    along_n, across_n = samples
    centre, heading = states[..., :2], states[..., 2]
    half_l = states[..., 3].clamp(min=0.1) / 2 + margin_m
    half_w = states[..., 4].clamp(min=0.1) / 2 + margin_m
    unit = lambda k: (torch.arange(k, dtype=states.dtype, device=states.device) + 0.5) / k * 2 - 1  # noqa: E731
    u, v = (axis.flatten() for axis in torch.meshgrid(unit(along_n), unit(across_n), indexing="ij"))  # in [-1, 1]
    forward = torch.stack([heading.cos(), heading.sin()], dim=-1)
    du, dv = u * half_l[..., None], v * half_w[..., None]  # (B, N, P)
    x = centre[..., :1] + du * forward[..., :1] - dv * forward[..., 1:]
    y = centre[..., 1:] + du * forward[..., 1:] + dv * forward[..., :1]
    area = (2 * half_l) * (2 * half_w) / (along_n * across_n)
    return x, y, forward, area


def lidar_box_velocities(current: Tensor, earlier: Tensor, states: Tensor, velocities: Tensor, bev_radius: float,
                         interval_s: float, search_m: float = SEARCH_M, step_m: float = STEP_M,
                         margin_m: float = MARGIN_M, min_returns: float = MIN_RETURNS) -> Tensor:
    """Velocities (B, N, 2) m/s in the ego frame of the (B, N, 5) ``states`` measured by the shift that best lays
    the ``current`` (B, 1, R, R) LiDAR histogram's returns in each box onto the ``earlier`` one's (the same grid,
    ``interval_s`` seconds before); ``velocities`` (B, N, 2): the network's, the search's centre and the fallback."""
    if current.shape != earlier.shape or current.dim() != 4 or current.shape[1] != 1:
        raise ValueError(f"lidar_box_velocities: current {tuple(current.shape)} and earlier {tuple(earlier.shape)} "
                         "must both be (B, 1, R, R)")
    if states.shape[:-1] != velocities.shape[:-1] or states.shape[-1] != 5 or velocities.shape[-1] != 2:
        raise ValueError(f"lidar_box_velocities: states {tuple(states.shape)} must be (B, N, 5) and velocities "
                         f"{tuple(velocities.shape)} (B, N, 2)")
    if not interval_s > 0 or not search_m > 0 or not step_m > 0:
        raise ValueError(f"lidar_box_velocities: interval_s={interval_s}, search_m={search_m} and step_m={step_m} "
                         "must be > 0")
    current, earlier = current.float(), blur(earlier.float())
    states, velocities = states.float(), velocities.float()
    x, y, forward, area = box_sample_grid(states, margin_m)
    now = _sample(current, x, y, bev_radius)  # (B, N, P)
    cell_area = (2 * bev_radius / current.shape[-1]) ** 2
    returns = now.sum(-1) * area / cell_area  # (B, N) cells' worth of current returns in the box

    centre = (velocities * forward).sum(-1) * interval_s  # (B, N) the network's displacement along the heading
    offsets = torch.arange(-search_m, search_m + step_m / 2, step_m, dtype=states.dtype, device=states.device)
    scores = []
    for offset in offsets:  # one grid_sample per shift keeps memory at B x N x P
        shift = (centre + offset)[..., None]
        before = _sample(earlier, x - shift * forward[..., :1], y - shift * forward[..., 1:], bev_radius)
        scores.append((now * before).sum(-1))
    scores = torch.stack(scores, dim=-1)  # (B, N, S)
    best = scores.argmax(dim=-1)
    inner = best.clamp(1, len(offsets) - 2)
    left, middle, right = (scores.gather(-1, (inner + k)[..., None])[..., 0] for k in (-1, 0, 1))
    curvature = left - 2 * middle + right
    refine = torch.where((best == inner) & (curvature < 0), 0.5 * (left - right) / curvature.clamp(max=-1e-12),
                         torch.zeros_like(middle))
    shift = centre + offsets[best] + refine * step_m
    measured = forward * (shift / interval_s)[..., None]
    usable = (returns >= min_returns) & (scores.amax(dim=-1) > 0)
    return torch.where(usable[..., None], measured, velocities)


__all__ = ["lidar_box_velocities", "box_sample_grid", "blur", "REFINE_SEARCH_M"]
