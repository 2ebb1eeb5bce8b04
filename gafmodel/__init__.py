"""gafmodel: the GAF world model, its renderer, the init action and the refiner.

Main entry points (see ``docs/architecture.md``)::

    from gafmodel import GafModelConfig, GaussianActionField
    model = GaussianActionField(GafModelConfig.preset("tiny"))
    gaussians = model(images, K)        # (B, V, 3, H, W) in [0, 1], K (B, V, 3, 3); camera 1 frame
    future = gaussians.future()         # means + delta_means
    world = gaussians.to_world(T_cam_from_world[:, 0])

Submodules: ``config``, ``backbone``, ``heads``, ``world_model``, ``losses``, ``metrics``, ``init_action``,
``mast3r`` (checkpoint loading), ``geometry`` (torch twins of ``gafdata.geometry``), ``render``.
"""

from __future__ import annotations

from gafmodel.config import GafModelConfig
from gafmodel.world_model import GaussianActionField, Gaussians

__all__ = ["GafModelConfig", "GaussianActionField", "Gaussians"]
