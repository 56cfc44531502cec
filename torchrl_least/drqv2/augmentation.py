"""DrQ-v2's random-shift image augmentation (``RandomShiftsAug`` of the official ``drqv2.py``)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["RandomShiftsAug"]


class RandomShiftsAug(nn.Module):
    """Shifts each image by a random integer offset in ``[-pad, pad]`` pixels along each axis.

    The image is padded by ``pad`` pixels with its border values (``replicate``), then resampled
    with ``grid_sample`` on a grid moved by the offset, exactly as DrQ-v2 does: the grid points are
    pixel centres, so the bilinear interpolation reproduces an integer crop of the padded image.

    Each image of the batch gets its own offset. ``shift`` fixes the offsets instead of drawing
    them: ``out[..., i, j] = x[..., clamp(i + dy), clamp(j + dx)]`` for ``shift = (dx, dy)``, so a
    zero shift is the identity (up to float rounding; exact for integer dtypes, which are rounded
    back). The output has the input's shape and dtype.

    Args:
        pad: the largest shift, in pixels (DrQ-v2: 4). ``0`` makes the module the identity.

    Examples:
        >>> import torch
        >>> aug = RandomShiftsAug(pad=4)
        >>> x = torch.randint(0, 256, (2, 9, 84, 84), dtype=torch.uint8)
        >>> aug(x).shape, aug(x).dtype
        (torch.Size([2, 9, 84, 84]), torch.uint8)
        >>> bool((aug(x, shift=torch.zeros(2, 2, dtype=torch.long)) == x).all())
        True
    """

    def __init__(self, pad: int = 4) -> None:
        super().__init__()
        if isinstance(pad, bool) or not isinstance(pad, int) or pad < 0:
            raise ValueError(f"pad must be an int >= 0, got {pad!r}")
        self.pad = pad

    def forward(self, x: Tensor, shift: Tensor | None = None) -> Tensor:
        """Shifts ``x`` of shape ``(*batch, C, H, W)`` (``H == W``), per image of the batch.

        Args:
            x: images, any dtype (integer images are resampled in float and rounded back).
            shift: optional ``(*batch, 2)`` integer offsets ``(dx, dy)`` in ``[-pad, pad]``;
                ``None`` draws them uniformly.
        """
        if x.ndim < 4:
            raise ValueError(f"x must be (*batch, C, H, W) with a batch dimension, got shape {tuple(x.shape)}")
        *batch, channels, height, width = x.shape
        if height != width:
            raise ValueError(f"RandomShiftsAug needs square images (as DrQ-v2), got {height}x{width}")
        if self.pad == 0:
            return x
        pad = self.pad
        images = x.reshape(-1, channels, height, width)
        n = images.shape[0]
        dtype = x.dtype
        work = images if dtype.is_floating_point else images.float()
        if shift is None:
            offset = torch.randint(0, 2 * pad + 1, (n, 2), device=x.device)
        else:
            shift = shift.reshape(n, 2)
            if shift.dtype.is_floating_point or (shift.abs() > pad).any():
                raise ValueError(f"shift must hold integers in [-{pad}, {pad}], got {shift.tolist()}")
            offset = shift.to(x.device) + pad
        padded = F.pad(work, (pad,) * 4, mode="replicate")
        size = height + 2 * pad
        eps = 1.0 / size
        # The centres of the first `height` pixels of the padded image, in grid_sample's [-1, 1] units.
        arange = torch.linspace(-1.0 + eps, 1.0 - eps, size, device=x.device, dtype=work.dtype)[:height]
        arange = arange.unsqueeze(0).repeat(height, 1).unsqueeze(2)
        base_grid = torch.cat([arange, arange.transpose(1, 0)], dim=2).unsqueeze(0)  # (1, H, W, (x, y))
        grid = base_grid + offset.to(work.dtype).view(n, 1, 1, 2) * (2.0 / size)
        out = F.grid_sample(padded, grid, padding_mode="zeros", align_corners=False)
        if not dtype.is_floating_point:
            out = out.round_().clamp_(torch.iinfo(dtype).min, torch.iinfo(dtype).max).to(dtype)
        return out.reshape(*batch, channels, height, width)

    def extra_repr(self) -> str:
        return f"pad={self.pad}"
