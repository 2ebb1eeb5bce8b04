"""The action-vision-aligned refiner: gripper-mesh guidance, a denoising transformer and the DDIM loop.

- :mod:`gafmodel.refiner.guidance`: actionable multiview RGB guidance (the gripper rendered at every
  candidate pose of the chunk into every camera, over the current images).
- :mod:`gafmodel.refiner.network`: the transformer over cameras x horizon tokens.
- :mod:`gafmodel.refiner.diffusion`: :class:`ActionRefiner` (training loss and sampling) and the action
  parameterisation (relative pose in the current EE frame, min/max normalised).
"""

from gafmodel.refiner.diffusion import ActionRefiner, RefinerConfig
from gafmodel.refiner.guidance import Guidance, render_guidance

__all__ = ["ActionRefiner", "Guidance", "RefinerConfig", "render_guidance"]
