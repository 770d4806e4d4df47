import pytest

from diffnav.nn import JointConfig, LocalizerConfig


def tiny_localizer_config() -> LocalizerConfig:
    return LocalizerConfig(
        enc_width=8, enc_dilations=(1, 2), loc_channels=4, loc_size=16, width=32, depth=1, emb_dim=8
    )


def tiny_joint_config() -> JointConfig:
    return JointConfig(
        loc=tiny_localizer_config(),
        plan_width=8,
        plan_dilations=(1,),
        plan_channels=4,
        plan_size=32,
        channels=(8, 8, 16, 16),
        groups=4,
        cond_dim=16,
        emb_dim=8,
    )


@pytest.fixture
def tiny_configs():
    return {"localizer": tiny_localizer_config(), "joint": tiny_joint_config()}
