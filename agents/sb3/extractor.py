"""The features extractor for the grid plus pan state (`PanFeaturesExtractor`) and the
`policy_kwargs` that put it under an SB3 policy (agents/rllib/module.py reuses it)."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

from granular_env.checks import check_int, is_int

from .checks import require_sb3


def PanFeaturesExtractor(observation_space: Any, **kwargs: Any) -> Any:  # noqa: N802 - a class factory for lazy torch
    """Features of obs["grid"] (its block averages and first moments) and obs["state"]
    (`_features_extractor_class`'s GridStateExtractor).

    grid: a `pool` x `pool` block average (`block_mean`: it keeps the volume in each block,
    which is what the tasks score), then by default (`channels=()`) one linear layer over
    the averaged grid flattened. With `channels`, stride-2 3x3 convolutions of those widths
    come first, with two fixed channels of cell coordinates appended (CoordConv) so they know
    where in the pan the rice is: the extractor before issue 12's speed-up was pool 1 and
    channels (16, 32). The linear layer alone makes a PPO update about half as long on this
    2-core machine (CPU convolution backward at these small widths cost half of it) and
    learned Gather, Spread and Serve from scratch; Toss trains with the pooled convolutions
    (agents/hyperparameters.toml's [extractor] tables, docs/PERFORMANCE.md). Beside it, the
    grid's per-channel mass and centre (first moments), on the full grid: the centre of mass
    of the rice against the target is what Gather turns on. state: one linear layer. All
    concatenated, then one layer.
    """
    return _features_extractor_class()(observation_space, **kwargs)


def block_mean(x: Any, k: int) -> Any:
    """x (B, C, H, W) averaged over k x k blocks, zero-padded at the far edges to a multiple of
    k: a sum of k^2 strided views (here 1.3x faster than avg_pool2d's ceil mode, 4x faster
    than a reshape's mean). The padded blocks average the zeros in: the pooled coordinate
    channels read about half their edge value in the far-edge blocks, which hold the padding.
    Saved models call this by name: changing what it computes changes them."""
    if k == 1:
        return x
    from torch.nn import functional

    pad_h, pad_w = -x.shape[2] % k, -x.shape[3] % k
    if pad_h or pad_w:
        x = functional.pad(x, (0, pad_w, 0, pad_h))
    total = x[..., 0::k, 0::k]
    for i in range(k):
        for j in range(k):
            if i or j:
                total = total + x[..., i::k, j::k]
    return total / (k * k)


def _check_grid_arguments(pool: Any, channels: Any) -> None:
    """ValueError unless pool is an int >= 1 and channels a list or tuple of ints >= 1. Saved
    models' extractors call this by name when they are built again on loading."""
    check_int("pool", pool, 1, note=" (cells a side of the averaged blocks)")
    widths = channels if isinstance(channels, (list, tuple)) else None
    if widths is None or not all(is_int(w) and w >= 1 for w in widths):
        allowed = "a list or tuple of ints >= 1 (convolution widths; () for none)"
        raise ValueError(f"channels must be {allowed}, got {channels!r}")


@functools.cache
def _features_extractor_class() -> type:
    """The GridStateExtractor class, built on first use (saved models pickle it by value)."""
    require_sb3()
    import torch
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from torch import nn

    class GridStateExtractor(BaseFeaturesExtractor):
        """Features of {"grid": (3, H, W), "state": (S,)} (S = granular_env.env.STATE_SIZE);
        see `PanFeaturesExtractor`."""

        def __init__(
            self,
            observation_space,
            channels: Sequence[int] = (),
            pool: int = 2,
            grid_features: int = 64,
            state_features: int = 32,
            features_dim: int = 128,
        ):
            _check_grid_arguments(pool, channels)
            super().__init__(observation_space, features_dim)
            grid_space = observation_space["grid"]
            state_space = observation_space["state"]
            c, h, w = grid_space.shape
            ys = torch.linspace(-1.0, 1.0, h).view(1, 1, h, 1).expand(1, 1, h, w)
            xs = torch.linspace(-1.0, 1.0, w).view(1, 1, 1, w).expand(1, 1, h, w)
            self.register_buffer("coords", torch.cat([ys, xs], dim=1).contiguous())
            self.pool = pool
            self.register_buffer("pooled_coords", block_mean(self.coords, self.pool).contiguous())
            self.convolved = len(channels) > 0
            widths = [c + 2 if self.convolved else c, *channels]
            layers: list[nn.Module] = []
            for into, out in zip(widths, widths[1:]):
                layers += [nn.Conv2d(into, out, kernel_size=3, stride=2, padding=1), nn.ReLU()]
            self.cnn = nn.Sequential(*layers, nn.Flatten())
            with torch.no_grad():
                flat = self.cnn(torch.zeros(1, widths[0], *self.pooled_coords.shape[2:])).shape[1]
            self.grid_head = nn.Sequential(nn.Linear(flat, grid_features), nn.ReLU())
            self.state_net = nn.Sequential(nn.Linear(state_space.shape[0], state_features), nn.ReLU())
            moments = 3 * c
            self.head = nn.Sequential(nn.Linear(grid_features + state_features + moments, features_dim), nn.ReLU())

        def forward(self, observations):
            grid = observations["grid"]
            coords = self.coords.expand(grid.shape[0], -1, -1, -1)
            pooled = block_mean(grid, self.pool)
            if self.convolved:  # channels-last: oneDNN's convolution backward runs faster on it
                pooled = torch.cat([pooled, self.pooled_coords.expand(grid.shape[0], -1, -1, -1)], 1)
                pooled = pooled.contiguous(memory_format=torch.channels_last)
            conv = self.grid_head(self.cnn(pooled))
            mass = grid.sum(dim=(2, 3))
            safe = mass.clamp_min(1e-6)
            centre_y = (grid * coords[:, 0:1]).sum(dim=(2, 3)) / safe
            centre_x = (grid * coords[:, 1:2]).sum(dim=(2, 3)) / safe
            moments = torch.cat([mass / (grid.shape[-2] * grid.shape[-1]), centre_y, centre_x], dim=1)
            return self.head(torch.cat([conv, self.state_net(observations["state"]), moments], dim=1))

    return GridStateExtractor


def policy_kwargs(
    net_arch: Sequence[int] = (64, 64),
    log_std_init: float | None = -1.0,
    algo: str = "ppo",
    **extractor_kwargs: Any,
) -> dict:
    """SB3 policy_kwargs that use the grid+state extractor and a small MLP head.

    log_std_init -1 (action noise std 0.37, PPO only): at SB3's default std 1 the first
    policies are nearly uniform random, which tips the pan to its limits and flicks half the
    time, spilling most of the rice, and the value function never sees a useful state.
    algo ("ppo" or "sac"): SB3's own Adam settings for it (eps 1e-5 for PPO, torch's default
    for SAC), run as torch's fused Adam: the same update in one kernel per parameter
    instead of a dozen small ops (docs/PERFORMANCE.md).
    """
    if algo not in ("ppo", "sac"):
        raise ValueError(f"algo must be 'ppo' or 'sac', got {algo!r}")
    kwargs = {
        "features_extractor_class": _features_extractor_class(),
        "features_extractor_kwargs": extractor_kwargs,
        "net_arch": list(net_arch),
        "optimizer_kwargs": {"eps": 1e-5, "fused": True} if algo == "ppo" else {"fused": True},
    }
    if log_std_init is not None:
        kwargs["log_std_init"] = log_std_init
    return kwargs
