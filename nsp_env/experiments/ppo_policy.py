"""A PPO actor as a plain torch MLP: SB3's ``MlpPolicy`` weights in a safetensors file, read
without Stable-Baselines3 (navbench's ``ppo`` and ``ppo:<file.safetensors>`` controllers).

The file holds the actor of an SB3 ``ActorCriticPolicy`` (``mlp_extractor.policy_net.*``,
``action_net.*``, ``log_std``) and a header: ``format`` (`FORMAT`), ``schema_version``,
``config`` (observation size, hidden sizes, activation, action box) and ``card`` (the task it
was trained on and how). The deterministic action is SB3's: the Gaussian's mean clipped to the
action box. Values are in the social-navigation task's units: goal-frame accelerations, m/s^2.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from nsp_env.errors import ConfigError

FORMAT = "nsp-env/ppo-mlp"
SCHEMA_VERSION = 1
#: The shipped policy (navbench controller ``ppo``).
SHIPPED = "ppo_crowdnav_plaza"
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}


@dataclasses.dataclass(frozen=True)
class PPOPolicyConfig:
    """Shape of the actor: observation size, hidden layer sizes, activation, action box."""

    obs_dim: int
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    action_low: tuple[float, float] = (-5.0, -5.0)
    action_high: tuple[float, float] = (5.0, 5.0)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PPOPolicyConfig:
        if d.get("activation") not in ACTIVATIONS:
            raise ValueError(f"unknown activation {d.get('activation')!r}")
        return cls(
            obs_dim=int(d["obs_dim"]),
            hidden=tuple(int(h) for h in d["hidden"]),
            activation=str(d["activation"]),
            action_low=tuple(float(x) for x in d["action_low"]),
            action_high=tuple(float(x) for x in d["action_high"]),
        )


class PPOActor(nn.Module):
    """SB3's actor path: ``policy_net`` (Linear + activation per hidden layer), ``action_net``."""

    def __init__(self, config: PPOPolicyConfig):
        super().__init__()
        self.config = config
        layers: list[nn.Module] = []
        width = config.obs_dim
        for h in config.hidden:
            layers += [nn.Linear(width, h), ACTIVATIONS[config.activation]()]
            width = h
        self.policy_net = nn.Sequential(*layers)
        self.action_net = nn.Linear(width, 2)
        self.log_std = nn.Parameter(torch.zeros(2))
        self.register_buffer("low", torch.tensor(config.action_low, dtype=torch.float32))
        self.register_buffer("high", torch.tensor(config.action_high, dtype=torch.float32))

    def forward(self, obs: Tensor) -> Tensor:
        """``[B, obs_dim]`` -> ``[B, 2]`` deterministic actions (mean, clipped to the box)."""
        mean = self.action_net(self.policy_net(obs.to(torch.float32)))
        return torch.maximum(torch.minimum(mean, self.high), self.low)

    @torch.no_grad()
    def act(self, obs: Any) -> Tensor:
        """Actions for a numpy or torch batch of observations (checked against obs_dim)."""
        x = torch.as_tensor(obs, dtype=torch.float32)
        if x.dim() != 2 or x.shape[1] != self.config.obs_dim:
            raise ConfigError(
                f"the PPO policy reads observations [B, {self.config.obs_dim}], got "
                f"{list(x.shape)}: it was trained on the social-navigation task "
                "(CrowdNavVectorEnv's egocentric observations; navbench --task social)"
            )
        return self.forward(x)


def _state_keys(config: PPOPolicyConfig) -> dict[str, tuple[int, ...]]:
    """SB3 state-dict names and shapes of the actor (``mlp_extractor.policy_net.<2i>``)."""
    keys: dict[str, tuple[int, ...]] = {}
    width = config.obs_dim
    for i, h in enumerate(config.hidden):
        keys[f"mlp_extractor.policy_net.{2 * i}.weight"] = (h, width)
        keys[f"mlp_extractor.policy_net.{2 * i}.bias"] = (h,)
        width = h
    keys["action_net.weight"] = (2, width)
    keys["action_net.bias"] = (2,)
    keys["log_std"] = (2,)
    return keys


def actor_tensors(sb3_state: dict[str, Tensor], config: PPOPolicyConfig) -> dict[str, Tensor]:
    """The actor's tensors of an SB3 ``policy.state_dict()`` (the critic is left out)."""
    return {k: sb3_state[k].detach().cpu().contiguous() for k in _state_keys(config)}


def save_ppo_policy(
    path: str | os.PathLike,
    tensors: dict[str, Tensor],
    config: PPOPolicyConfig,
    card: dict[str, Any] | None = None,
) -> Path:
    """Write the actor's tensors (SB3 names, `actor_tensors`) and header, atomically."""
    from safetensors.torch import save_file

    from nsp_env.io import atomic_write

    path = Path(path)
    metadata = {
        "format": FORMAT,
        "schema_version": str(SCHEMA_VERSION),
        "config": json.dumps(config.to_dict()),
        "card": json.dumps(card or {}),
    }
    atomic_write(path, lambda tmp: save_file(tensors, str(tmp), metadata=metadata))
    return path


def resolve_ppo_policy(name: str | os.PathLike | None) -> Path:
    """The shipped policy (None or ``"ppo_crowdnav_plaza"``) or a ``.safetensors`` path."""
    from nsp_env.models.registry import CHECKPOINT_DIR

    if name is None or str(name) == SHIPPED:
        path = CHECKPOINT_DIR / f"{SHIPPED}.safetensors"
        if not path.is_file():
            raise ConfigError(
                f"the shipped PPO policy {path} is missing; reinstall nsp-env or train one "
                "with examples/train_ppo_crowdnav.py and pass ppo:<file.safetensors>"
            )
        return path
    path = Path(name)
    if not path.is_file():
        raise ConfigError(
            f"PPO policy file {path} not found; give the path to a .safetensors file written "
            "by examples/train_ppo_crowdnav.py"
        )
    return path


def load_ppo_policy(
    name: str | os.PathLike | None = None, obs_dim: int | None = None
) -> tuple[PPOActor, dict[str, Any]]:
    """(actor in eval mode, model card) from the shipped policy or a file; `ConfigError` for
    a file that is not one, is corrupt, or reads another observation size than ``obs_dim``."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    from nsp_env.models.checkpoint import CheckpointError, read_header

    path = resolve_ppo_policy(name)
    hint = "write one with examples/train_ppo_crowdnav.py"
    try:
        meta = read_header(path)
    except CheckpointError as err:
        raise ConfigError(f"{path} is not a PPO policy file: {err}") from None
    if meta.get("format") != FORMAT:
        raise ConfigError(
            f"{path} is not a PPO policy file (its format is {meta.get('format')!r}, expected "
            f"{FORMAT!r}); {hint}"
        )
    if meta.get("schema_version") != str(SCHEMA_VERSION):
        raise ConfigError(
            f"{path} has PPO policy schema version {meta.get('schema_version')!r}; this nsp-env "
            f"reads {SCHEMA_VERSION}: retrain it ({hint})"
        )
    try:
        config = PPOPolicyConfig.from_dict(json.loads(meta["config"]))
        card = json.loads(meta.get("card", "{}"))
    except (KeyError, ValueError, TypeError) as err:
        raise ConfigError(f"{path}: unreadable PPO policy header ({err}); {hint}") from None
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as err:
        raise ConfigError(f"{path}: corrupt PPO policy file ({err}); {hint}") from None
    expected = _state_keys(config)
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    shapes = [k for k in expected if k in tensors and tuple(tensors[k].shape) != expected[k]]
    if missing or unexpected or shapes:
        raise ConfigError(
            f"{path}: PPO weights do not match their config (missing {missing[:3]}, "
            f"unexpected {unexpected[:3]}, wrong shape {shapes[:3]}); {hint}"
        )
    if not all(bool(torch.isfinite(t).all()) for t in tensors.values()):
        raise ConfigError(f"{path}: PPO weights contain NaN or inf; {hint}")
    if obs_dim is not None and int(obs_dim) != config.obs_dim:
        raise ConfigError(
            f"{path}: the PPO policy reads {config.obs_dim} observation entries, the env gives "
            f"{obs_dim}: it was trained on another observation layout "
            f"(card: {card.get('task', 'unknown task')}); evaluate it on that task"
        )
    actor = PPOActor(config)
    state = {
        "policy_net." + k[len("mlp_extractor.policy_net.") :]
        if k.startswith("mlp_extractor.policy_net.")
        else k: v
        for k, v in tensors.items()
    }
    state["low"], state["high"] = actor.low, actor.high
    actor.load_state_dict(state, strict=True)
    return actor.eval(), card
