"""Exact symmetries of the readout tensor, used as training-time augmentation.

The profiles' crop is a square centred on the principal point, so mirroring the crop about its
vertical or horizontal midline, or transposing it, is exactly what the sensor would have seen
had the whole scene been mirrored or rotated about the optical axis (the downscale blocks
map onto blocks; events outside the crop stay outside). The labels follow in closed form:

    mirror u (X → −X):  θ → 180° − θ      mirror v (Y → −Y):  θ → −θ
    transpose (X ↔ Y):  θ → 90° − θ       R and τ unchanged

The eight compositions are the dihedral group of the square (rotations by 90° and mirrors).
Every θ bin edge is a multiple of 30°, so bins map onto bins. Physics is symmetric under all of
them for the ball (gravity along the optical axis) and under ``mirror u`` for the dart (gravity
along +Y); the other seven bend a dart's drop (≤ 8 mm over a 40 ms flight) sideways.
"""

from __future__ import annotations

import torch

from edge_ttc.errors import ConfigError

# (transpose, mirror u, mirror v) per group element; "flip_x" keeps only identity and mirror u.
ELEMENTS = {
    "d4": [(t, fu, fv) for t in (False, True) for fu in (False, True) for fv in (False, True)],
    # the mirrors and the half turn: the group of a centred crop that need not be square
    "d2": [(False, fu, fv) for fu in (False, True) for fv in (False, True)],
    "flip_x": [(False, False, False), (False, True, False)],
    "none": [(False, False, False)],
}
N_THETA = 12


def theta_map(element: tuple[bool, bool, bool], n_theta: int = N_THETA) -> list[int]:
    """θ bin j -> its bin after the transform (applied as transpose, then the mirrors)."""
    width = 360.0 / n_theta
    out = []
    for j in range(n_theta):
        th = (j + 0.5) * width
        transpose, mirror_u, mirror_v = element
        if transpose:
            th = 90.0 - th
        if mirror_u:
            th = 180.0 - th
        if mirror_v:
            th = -th
        out.append(int((th % 360.0) // width))
    return out


def check_profile(profile, mode: str) -> None:
    if mode not in ELEMENTS:
        raise ConfigError(f"symmetry must be one of {list(ELEMENTS)}, got {mode!r}")
    if mode == "none":
        return
    fb, sensor = profile.filterbank, profile.sensor
    x0, y0, w, h = fb.crop
    d = fb.downscale
    centre = ((x0 + w / 2) * d - 0.5, (y0 + h / 2) * d - 0.5)
    if w != h or centre != ((sensor.width - 1) / 2, (sensor.height - 1) / 2):
        raise ConfigError(f"symmetry {mode!r} needs a square crop centred on the sensor; "
                          f"profile {profile.name!r} has crop {list(fb.crop)}")


def transform(x: torch.Tensor, element: tuple[bool, bool, bool]) -> torch.Tensor:
    """One group element on (..., H, W): transpose, then mirror u (columns), mirror v (rows)."""
    transpose, mirror_u, mirror_v = element
    if transpose:
        x = x.transpose(-2, -1)
    dims = [d for d, on in ((-1, mirror_u), (-2, mirror_v)) if on]
    return x.flip(dims) if dims else x


def inverse_transform(x: torch.Tensor, element: tuple[bool, bool, bool]) -> torch.Tensor:
    """The inverse of ``transform``: the mirrors, then the transpose (each is its own inverse)."""
    transpose, mirror_u, mirror_v = element
    dims = [d for d, on in ((-1, mirror_u), (-2, mirror_v)) if on]
    x = x.flip(dims) if dims else x
    return x.transpose(-2, -1) if transpose else x


class Symmetry:
    """Applies a random group element per example (seeded by the caller's generator)."""

    def __init__(self, mode: str, n_theta: int = N_THETA):
        if mode not in ELEMENTS:
            raise ConfigError(f"symmetry must be one of {list(ELEMENTS)}, got {mode!r}")
        self.elements = ELEMENTS[mode]
        self.maps = torch.tensor([theta_map(e, n_theta) for e in self.elements])

    def draw(self, n: int, gen: torch.Generator) -> torch.Tensor:
        """Which element (an index into ``elements``) each of n examples gets."""
        return torch.randint(len(self.elements), (n,), generator=gen)

    def apply(self, x: torch.Tensor, theta_bin: torch.Tensor, pick: torch.Tensor):
        """(x', θ') with element ``pick[i]`` on example i; new tensors, inputs untouched."""
        out = torch.empty_like(x)
        for k, element in enumerate(self.elements):
            idx = torch.nonzero(pick == k).flatten()
            if idx.numel():
                out[idx] = transform(x[idx], element)
        return out, self.maps.to(theta_bin.device)[pick.to(theta_bin.device), theta_bin]

    def __call__(self, x: torch.Tensor, theta_bin: torch.Tensor, gen: torch.Generator):
        if len(self.elements) == 1:
            return x, theta_bin
        return self.apply(x, theta_bin, self.draw(x.shape[0], gen))
