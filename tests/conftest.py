"""Shared fixtures: tiny random-init models and their exported bundles (torch imported lazily)."""

import pytest


def _tiny_model(kind: str, seed: int):
    """A small diffnav.nn model with every parameter perturbed (no zero-init output layers)."""
    import torch

    from diffnav.nn import JointConfig, LocalizerConfig, build_model

    loc = LocalizerConfig(
        enc_width=8, enc_dilations=(1, 2), loc_channels=4, loc_size=16, width=32, depth=1, emb_dim=8
    )
    config = loc
    if kind == "joint":
        config = JointConfig(
            loc=loc,
            plan_width=8,
            plan_dilations=(1, 2),
            plan_channels=4,
            plan_size=16,
            channels=(8, 8, 16, 16),
            kernel=3,
            groups=4,
            cond_dim=16,
            emb_dim=8,
        )
    torch.manual_seed(seed)
    model = build_model(kind, config).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return model


@pytest.fixture(scope="session")
def tiny_models():
    """{"localizer": model, "joint": model}: tiny random-init torch models."""
    return {"localizer": _tiny_model("localizer", 0), "joint": _tiny_model("joint", 1)}


@pytest.fixture(scope="session")
def tiny_models_dir(tmp_path_factory, tiny_models):
    """A models dir holding joint@test (the default) and localizer@test, exported with diffnav_export."""
    from diffnav_export.bundle import export_bundle

    root = tmp_path_factory.mktemp("models")
    for kind, model in tiny_models.items():
        export_bundle(model, {}, root / kind, name=kind, version="test", default=kind == "joint")
    return root
