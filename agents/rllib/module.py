"""The network as an RLModule (`grid_state_module_class`: SB3's features extractor under
policy and value MLPs) and `RLlibPolicy`, a trained RLModule behind agents/policy.py's interface."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from .checks import require_ray

MODULE_PATH = Path("learner_group") / "learner" / "rl_module" / "default_policy"


@functools.cache
def grid_state_module_class() -> type:
    """The GridStateModule class (built on first use: torch and ray load lazily)."""
    require_ray()
    import torch
    from ray.rllib.core.columns import Columns
    from ray.rllib.core.rl_module.apis import ValueFunctionAPI
    from ray.rllib.core.rl_module.torch import TorchRLModule
    from torch import nn

    from agents.sb3 import _features_extractor_class

    def mlp(sizes: list[int]) -> nn.Sequential:
        layers: list[nn.Module] = []
        for k in range(len(sizes) - 1):
            layers.append(nn.Linear(sizes[k], sizes[k + 1]))
            if k < len(sizes) - 2:
                layers.append(nn.Tanh())
        return nn.Sequential(*layers)

    class GridStateModule(TorchRLModule, ValueFunctionAPI):
        """Features (SB3's GridStateExtractor) -> policy mean (+ free log-std) and value.

        model_config: net_arch (64, 64), log_std_init -1.0, extractor (GridStateExtractor's
        keyword arguments)."""

        def setup(self) -> None:
            config = self.model_config or {}
            arch = list(config.get("net_arch", (64, 64)))
            self.encoder = _features_extractor_class()(self.observation_space, **config.get("extractor", {}))
            features = self.encoder.features_dim
            actions = int(np.prod(self.action_space.shape))
            self.pi = mlp([features, *arch, actions])
            self.vf = mlp([features, *arch, 1])
            self.log_std = nn.Parameter(torch.full((actions,), float(config.get("log_std_init", -1.0))))

        def _dist_inputs(self, features: Any) -> Any:
            mean = self.pi(features)
            return torch.cat([mean, self.log_std.expand_as(mean)], dim=-1)

        def _forward(self, batch: dict, **kwargs: Any) -> dict:
            return {Columns.ACTION_DIST_INPUTS: self._dist_inputs(self.encoder(batch[Columns.OBS]))}

        def _forward_train(self, batch: dict, **kwargs: Any) -> dict:
            features = self.encoder(batch[Columns.OBS])
            return {Columns.ACTION_DIST_INPUTS: self._dist_inputs(features), Columns.EMBEDDINGS: features}

        def compute_values(self, batch: dict, embeddings: Any = None) -> Any:
            if embeddings is None:
                embeddings = self.encoder(batch[Columns.OBS])
            return self.vf(embeddings).squeeze(-1)

    return GridStateModule


class RLlibPolicy:
    """An RLModule behind the shared Policy interface: act(obs) -> (3,) or (B, 3) actions,
    the distribution's mean (deterministic) clipped to the action space."""

    def __init__(self, module: Any):
        self.module = module

    @classmethod
    def load(cls, checkpoint: str | Path) -> RLlibPolicy:
        """From an Algorithm checkpoint directory (or its RLModule's own directory)."""
        require_ray()
        from ray.rllib.core.rl_module.rl_module import RLModule

        path = Path(checkpoint).resolve()
        if (path / MODULE_PATH).exists():
            path = path / MODULE_PATH
        if not path.exists():
            raise FileNotFoundError(f"no RLlib checkpoint at {checkpoint}")
        return cls(RLModule.from_checkpoint(path))

    def reset(self, env_ids: Any = None) -> None:
        pass

    def act(self, obs: Any) -> np.ndarray:
        import torch
        from ray.rllib.core.columns import Columns

        if not isinstance(obs, dict) or "grid" not in obs or "state" not in obs:
            raise TypeError("obs must be the env's observation dict with keys 'grid' and 'state'")
        single = np.ndim(obs["state"]) == 1
        batch = {
            k: torch.as_tensor(np.asarray(v, dtype=np.float32)[None] if single else np.asarray(v, dtype=np.float32))
            for k, v in obs.items()
        }
        with torch.no_grad():
            inputs = self.module.forward_inference({Columns.OBS: batch})[Columns.ACTION_DIST_INPUTS]
        actions = np.clip(inputs[..., : inputs.shape[-1] // 2].numpy(), -1.0, 1.0).astype(np.float32)
        return actions[0] if single else actions
