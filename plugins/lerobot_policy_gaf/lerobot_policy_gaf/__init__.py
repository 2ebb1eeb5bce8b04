"""GAF policy plugin for LeRobot: ``--policy.type=gaf`` (see :class:`GafConfig` for the manual)."""

from .configuration_gaf import GafConfig
from .modeling_gaf import GafPolicy
from .processor_gaf import make_gaf_pre_post_processors

__all__ = ["GafConfig", "GafPolicy", "make_gaf_pre_post_processors"]
