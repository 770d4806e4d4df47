"""Torch networks: map encoders, the localizer, the joint model, EDM preconditioning and loss."""

from diffnav.nn.config import JointConfig, LocalizerConfig, config_from_dict
from diffnav.nn.joint import JointModel
from diffnav.nn.localizer import LocalizerModel


def build_model(kind: str, config: LocalizerConfig | JointConfig | None = None):
    """A fresh model of `kind` ("localizer" | "joint"), default config unless given."""
    if kind == "localizer":
        return LocalizerModel(config or LocalizerConfig())
    if kind == "joint":
        return JointModel(config or JointConfig())
    raise ValueError(f"unknown model kind {kind!r}; expected localizer or joint")


__all__ = [
    "JointConfig",
    "JointModel",
    "LocalizerConfig",
    "LocalizerModel",
    "build_model",
    "config_from_dict",
]
