"""One config dataclass per model (nanoGPT style): every architecture choice in one place.

Sizes are chosen for CPU training (at most 3 hours on 2 cores) and CPU serving with
ONNX Runtime; the measured parameters, MACs and speed go into each run's model card.
"""

from dataclasses import asdict, dataclass, field


@dataclass
class LocalizerConfig:
    """MLP denoiser of one pose, conditioned on map features sampled at the LIDAR ray endpoints."""

    enc_width: int = 16  # channels of the map encoder's conv layers
    enc_dilations: tuple[int, ...] = (1, 2, 4, 8)  # one residual 3x3 conv per entry (receptive field)
    loc_channels: int = 8  # Cl: channels of the localization feature map sampled at each ray endpoint
    loc_size: int = 32  # Hl = Wl: 32 -> one feature cell per 2 pixels (64 / loc_size must be 2 or 4)
    width: int = 256  # hidden width of the MLP (MACs ~ 612*width + 2*depth*width^2 per pose)
    depth: int = 4  # residual MLP blocks after the input layer
    emb_dim: int = 32  # sinusoidal embedding of c_noise = ln(sigma) / 4
    sigma_data: float = 0.5  # EDM data std of x, y and of the heading's unit vector components

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class JointConfig:
    """1D temporal U-Net over the path plus a localizer branch that denoises the first pose."""

    loc: LocalizerConfig = field(default_factory=LocalizerConfig)  # encoder H + MLP branch on pose 1
    plan_width: int = 16  # channels of the planning map encoder G's conv layers
    plan_dilations: tuple[int, ...] = (1, 2, 4, 8)  # residual dilated 3x3 convs of G
    plan_channels: int = 16  # Cp: local conditioning features sampled at every noisy pose
    plan_size: int = 32  # Hp = Wp
    channels: tuple[int, ...] = (32, 48, 64, 96)  # U-Net widths at horizon 32, 16, 8, 4 (3 stages)
    kernel: int = 5  # temporal kernel of the residual blocks
    groups: int = 8  # GroupNorm groups (divides every entry of `channels`)
    cond_dim: int = 128  # FiLM vector: goal + sigma embedding + the localizer branch's hidden state
    emb_dim: int = 32  # sinusoidal embedding of c_noise for the FiLM vector
    sigma_data: float = 0.5  # EDM data std (same for the branch and the path)

    def to_dict(self) -> dict:
        return asdict(self)


def config_from_dict(kind: str, data: dict) -> LocalizerConfig | JointConfig:
    """Rebuild a config saved with `to_dict` (tuples come back from JSON as lists)."""

    def fix(cls, values):
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
        return cls(**values)

    if kind == "localizer":
        return fix(LocalizerConfig, data)
    if kind == "joint":
        values = dict(data)
        values["loc"] = fix(LocalizerConfig, values["loc"])
        return fix(JointConfig, values)
    raise ValueError(f"unknown model kind {kind!r}; expected localizer or joint")
