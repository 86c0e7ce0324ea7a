"""Observation encoders in front of the MLP trunk: a CNN over one image-like block of a flat observation.

The runner keeps every observation a flat ``[N, D]`` float vector (one Box, one storage tensor). An env
whose observation holds an image-like block describes it with two attributes: ``obs_layout[name]``
(the block's slice of the flat vector) and ``obs_shapes[name]`` (its structure, channel first), e.g.
``BatchedNav(obs="lidar")``: ``lidar`` = ``(1, 36, 4)`` (channel, azimuth, elevation);
``obs="camera"``: ``camera`` = ``(3, 80, 80)``. With ``network.encoder: cnn`` the trunk starts with a
:class:`ImageEncoder`: the block is reshaped to its structure and passed through the convolutions;
the flattened features are concatenated after the rest of the observation (as in section 4.2 of the
thesis *Autonomous Drone Control: A Reinforcement Learning Approach*: "features flattened and
concatenated with the other modalities, the robot state"), and the MLP follows.

Every convolution is zero-padded by ``kernel // 2`` on each side, so a block narrower than a kernel
(the LiDAR's 4 elevations under the thesis's 4×4 and 3×3 kernels) still gives an output:
``(1, 36, 4)`` → 32 × 19 × 3 → 64 × 10 × 2 → 64 × 5 × 1 = 320 features with the thesis's CNN.

An axis the env marks periodic (``obs_periodic[name]``: the LiDAR's azimuths, which go round the full
360°) is padded circularly instead (``network.cnn_periodic_padding=circular``, the default): by
``kernel // 2`` before and ``kernel − 1 − kernel // 2`` after, so a stride-``s`` layer maps ``H`` rows
to ``ceil(H / s)``, and a ring of ``H`` azimuths divisible by ``s`` to a ring of ``H / s``: rotating the
scan by ``s·j`` azimuths rotates the layer's output by ``j`` rows, exactly. Zero padding would put an
artificial edge at azimuth 0, straight ahead. The thesis's CNN then gives 36 → 18 → 9 → 5 azimuth rows
(the same 320 features); ``zeros`` is the padding of runs saved before the choice existed, and a
checkpoint whose recipe lacks the key is rebuilt with it.

``network.cnn_impl`` picks how the convolutions are computed, never what they compute: the
parameters are the same ``nn.Conv2d`` modules (same names and shapes) under every choice, so a
checkpoint trained with one loads and runs with another. ``conv2d``: the modules themselves
(oneDNN / the native kernels); ``channels_last``: ``F.conv2d`` on channels-last input and weights;
``im2col``: per layer one zero pad, ``Tensor.unfold`` into patches and one matmul with the weight
viewed ``[out, in·k·k]``, activations kept channel-last between layers (the outputs agree with
``conv2d`` to float rounding, not bit for bit).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from reciperl.nn.init import init_linear
from reciperl.nn.mlp import ACTIVATIONS, FUNCTIONAL_ACTIVATIONS

#: ``network.cnn_impl``: how the encoder computes its convolutions (same parameters under each)
CNN_IMPLS = ("conv2d", "channels_last", "im2col")
#: ``network.cnn_periodic_padding``: how the block's periodic axes are padded
PERIODIC_PADDINGS = ("circular", "zeros")


@dataclass(frozen=True)
class ImageBlock:
    """Where an image-like block sits in the flat observation and what shape it has."""

    name: str  # the env's name for the block (``lidar``, ``camera``)
    start: int  # first index of the block in the flat observation
    stop: int  # one past its last index
    shape: tuple[int, ...]  # (channels, height, width), channel first
    periodic: tuple[int, ...] = ()  # axes of ``shape`` that wrap around (1 = height, 2 = width), e.g. the LiDAR's azimuths

    def __post_init__(self) -> None:
        n = 1
        for s in self.shape:
            n *= s
        if len(self.shape) != 3 or n != self.stop - self.start:
            raise ValueError(f"image block {self.name!r}: shape {self.shape} does not fill slice [{self.start}, {self.stop})")
        if any(a not in (1, 2) for a in self.periodic):
            raise ValueError(f"image block {self.name!r}: periodic axes {self.periodic} must be 1 (height) or 2 (width)")


def image_block(env: object, name: str = "") -> ImageBlock:
    """The image block ``name`` of an env (``""``: its only one), with a readable error if there is none."""
    shapes: dict[str, tuple[int, ...]] = dict(getattr(env, "obs_shapes", {}) or {})
    layout = getattr(env, "obs_layout", {}) or {}
    env_id = getattr(env, "env_id", type(env).__name__)
    if not shapes:
        raise ValueError(
            f"network.encoder=cnn needs an observation with an image block, and {env_id} has none; "
            "use network.encoder=flat, or an env with one (reciperl/NavSpikesLidar-v0, reciperl/NavSpikesCamera-v0)")
    if not name:
        if len(shapes) > 1:
            raise ValueError(f"{env_id} has several image blocks ({', '.join(shapes)}); choose one with network.cnn_block")
        name = next(iter(shapes))
    if name not in shapes or name not in layout:
        raise ValueError(f"network.cnn_block={name!r}: {env_id} has the image blocks {', '.join(shapes)}")
    sl = layout[name]
    periodic = tuple(int(a) for a in (getattr(env, "obs_periodic", {}) or {}).get(name, ()))
    return ImageBlock(name, int(sl.start), int(sl.stop), tuple(int(s) for s in shapes[name]), periodic)


class ImageEncoder(nn.Module):
    """Flat observation ``[N, D]`` → ``[rest of the observation, CNN features]`` ``[N, out_dim]``."""

    def __init__(
        self,
        obs_dim: int,
        block: ImageBlock,
        filters: tuple[int, ...],
        kernels: tuple[int, ...],
        strides: tuple[int, ...],
        activation: str = "relu",
        init: str = "kaiming_uniform",
        gain: float = 1.4142135623730951,
        zero_bias: bool = True,
        impl: str = "conv2d",
        periodic_padding: str = "circular",
    ) -> None:
        super().__init__()
        if impl not in CNN_IMPLS:
            raise ValueError(f"network.cnn_impl={impl!r} is not valid; choose one of {', '.join(CNN_IMPLS)}")
        if periodic_padding not in PERIODIC_PADDINGS:
            raise ValueError(f"network.cnn_periodic_padding={periodic_padding!r} is not valid; choose one of {', '.join(PERIODIC_PADDINGS)}")
        if not (len(filters) == len(kernels) == len(strides)) or not filters:
            raise ValueError(f"network.cnn_filters, cnn_kernels and cnn_strides need one entry per layer, got "
                             f"{len(filters)}, {len(kernels)} and {len(strides)}")
        if block.stop > obs_dim:
            raise ValueError(f"image block {block.name!r} ends at {block.stop}, past the observation's {obs_dim} values")
        self.block = block
        self.impl = impl
        self._before, self._after = block.start > 0, block.stop < obs_dim  # which parts of the rest exist
        circ = periodic_padding == "circular"
        self.wrap = (circ and 1 in block.periodic, circ and 2 in block.periodic)  # (height, width) padded circularly
        # per layer ((top, bottom), (left, right)); a wrapped axis is padded by slicing and concatenating
        # before the convolution, whose nn.Conv2d zero-pads only the other axis (as it always padded both)
        self._pads: list[tuple[tuple[int, int], tuple[int, int]]] = []
        layers: list[nn.Module] = []
        c, h, w = block.shape
        for f, k, s in zip(filters, kernels, strides):
            ph, pw = ((k // 2, k - 1 - k // 2) if wrap else (k // 2, k // 2) for wrap in self.wrap)
            conv = nn.Conv2d(c, f, k, stride=s, padding=tuple(0 if wrap else k // 2 for wrap in self.wrap))
            init_linear(conv, init, gain, zero_bias)
            layers += [conv, ACTIVATIONS[activation]()]
            self._pads.append((ph, pw))
            c, h, w = f, (h + sum(ph) - k) // s + 1, (w + sum(pw) - k) // s + 1
        self.cnn = nn.Sequential(*layers)
        self.features = c * h * w
        self.out_dim = obs_dim - (block.stop - block.start) + self.features

    def forward(self, x: Tensor) -> Tensor:
        b = self.block
        img = x[:, b.start : b.stop].reshape(x.shape[0], *b.shape)  # a view: the slice's rows are contiguous
        feats = self.image_features(img)
        # one concatenation: the rest of the observation (before and after the block, empty parts
        # left out) and the features; the result is the same as concatenating the rest first
        parts = ([x[:, : b.start]] if self._before else []) + ([x[:, b.stop :]] if self._after else [])
        return torch.cat((*parts, feats), -1)

    def image_features(self, img: Tensor) -> Tensor:
        """``[N, C, H, W]`` → the flattened CNN features ``[N, features]`` (channel, row, column order)."""
        if self.impl == "conv2d":
            if not any(self.wrap):
                return self.cnn(img).flatten(1)
            x = img
            for i, (conv, act) in enumerate(self._layers()):
                x = act(conv(self._pad(x, i, 2, zeros=False)))
            return x.flatten(1)
        if self.impl == "channels_last":
            return self._channels_last(img)
        return self._im2col(img)

    def _layers(self) -> list[tuple[nn.Conv2d, nn.Module]]:
        mods = list(self.cnn)
        return [(mods[i], mods[i + 1]) for i in range(0, len(mods), 2)]  # type: ignore[misc]

    @staticmethod
    def _act(act: nn.Module, x: Tensor) -> Tensor:
        f = FUNCTIONAL_ACTIVATIONS.get(type(act))
        return f(x) if f is not None else act(x)

    def _channels_last(self, img: Tensor) -> Tensor:
        cl = torch.channels_last
        x = img.contiguous(memory_format=cl)
        for i, (conv, act) in enumerate(self._layers()):
            if any(self.wrap):
                x = self._pad(x, i, 2, zeros=False).contiguous(memory_format=cl)
            # the weight is converted per call (a small copy that autograd routes back): the
            # parameter itself stays a contiguous view of the optimiser's flat buffer
            x = self._act(act, F.conv2d(x, conv.weight.contiguous(memory_format=cl), conv.bias, conv.stride, conv.padding))
        return x.flatten(1)

    def _im2col(self, img: Tensor) -> Tensor:
        n = img.shape[0]
        x = img.permute(0, 2, 3, 1)  # [N, H, W, C]: channel-last between layers, no transposes
        for i, (conv, act) in enumerate(self._layers()):
            (k, _), (s, _) = conv.kernel_size, conv.stride
            x = self._pad(x, i, 1, zeros=True)  # also makes the input contiguous
            cols = x.unfold(1, k, s).unfold(2, k, s)  # [N, Ho, Wo, C, k, k]: the weight's (in, kh, kw) order
            ho, wo = cols.shape[1], cols.shape[2]
            w = conv.weight.reshape(conv.out_channels, -1)  # [out, C·k·k]
            y = torch.addmm(conv.bias, cols.reshape(n * ho * wo, -1), w.t()) if conv.bias is not None \
                else cols.reshape(n * ho * wo, -1) @ w.t()
            x = self._act(act, y).reshape(n, ho, wo, conv.out_channels)
        return x.permute(0, 3, 1, 2).reshape(n, -1)  # the conv2d path's (C, H, W) flatten order

    def _pad(self, x: Tensor, layer: int, h_dim: int, zeros: bool) -> Tensor:
        """Layer ``layer``'s input padding of ``x``, whose height is dimension ``h_dim`` and width the next
        (2 for ``[N, C, H, W]``, 1 for channel-last ``[N, H, W, C]``): wrapped axes circularly (a pad wider
        than the axis wraps round it again), and the others with zeros when ``zeros`` (im2col; the
        convolution modules zero-pad those axes themselves)."""
        (pt, pb), (pl, pr) = self._pads[layer]
        pads = [0] * (2 * (x.dim() - h_dim))  # F.pad's (before, after) pairs, the last dimension first
        for dim, (lo, hi), wrap in ((h_dim, (pt, pb), self.wrap[0]), (h_dim + 1, (pl, pr), self.wrap[1])):
            if wrap:
                n = x.shape[dim]
                if lo <= n and hi <= n:  # slices and one concatenation: their backward is cheaper than a gather's
                    x = torch.cat((x.narrow(dim, n - lo, lo), x, x.narrow(dim, 0, hi)), dim)
                else:
                    x = x.index_select(dim, torch.arange(-lo, n + hi, device=x.device) % n)
            elif zeros:
                j = 2 * (x.dim() - 1 - dim)
                pads[j : j + 2] = [lo, hi]
        if not any(pads):
            return x.contiguous()
        return F.pad(x, tuple(pads))
